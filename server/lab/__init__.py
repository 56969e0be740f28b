"""The lab service on top of the station: the FastAPI app and its REST routers (``api/``), staff
and operator auth, the lab database, background jobs (fine-tuning, evaluation), rollouts, exports
and the viser 3D view."""
