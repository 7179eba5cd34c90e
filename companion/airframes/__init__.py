"""Controller designs per vehicle profile (written by ``adrc-sitl tune auto``): companion/airframes/<profile>.yaml."""
