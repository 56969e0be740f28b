"""Shared definitions every part imports: the arbitration maths and its kernel, the wire protocol,
the episode format and the policy interface. numpy, numba and msgpack only: nothing here imports
another part of the project, torch or FastAPI (``tests/test_import_graph.py`` keeps it so)."""
