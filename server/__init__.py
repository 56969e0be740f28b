"""blendagger server, one folder a layer, imports running one way (``tests/test_import_graph.py``):

- ``server.core``: arbitration, wire protocol, episode format, policy interface (numpy/msgpack);
- ``server.station``: the 30 Hz control loop, chunk broker, recorder, operator sessions;
- ``server.lab``: the FastAPI app, REST API, auth, database, jobs, exports, 3D view;
- ``server.cli``: the ``blendagger`` command;
- ``server.analysis`` and ``server.experiment``: the paper's metrics and the simulated study.

Importing this package imports neither torch nor FastAPI."""

__version__ = "0.1.0"
