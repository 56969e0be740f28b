"""The ``blendagger`` console script (``server.cli.main:main``): the composition root that wires
the station, the lab service, the worker and the adapters from their configs."""
