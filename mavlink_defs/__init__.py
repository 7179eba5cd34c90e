"""The wire contract: MAVLink dialect, PX4 mode encoding, frames and thrust scaling."""
