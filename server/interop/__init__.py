"""Interoperation with the field's tools: LeRobot and robomimic datasets, openpi and LeRobot policies."""
