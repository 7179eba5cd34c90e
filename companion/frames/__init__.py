"""Airframes: one physical description per multirotor (companion/airframe.py reads them): companion/frames/<name>.yaml."""
