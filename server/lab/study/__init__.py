"""Remote user studies: design, schedule, the study runner, export and simulated participants.

``models`` (tables, registered on ``server.lab.db.Base`` by ``server.lab.db``), ``design`` (a
study's frozen design), ``schedule`` (practice plan and balanced Latin square), ``service`` (the
runner the REST routers call; ``runner`` its participant side, ``station_hold`` the busy rule,
``set_switch`` the mode and policy per set), ``export`` (the CSV folder of docs/user-study.md),
``simulated`` (a simulated participant over the REST API and the operator websocket). Import the modules;
this package re-exports nothing so that ``server.lab.db`` can register the tables without cycles.
"""
