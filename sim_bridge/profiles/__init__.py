"""Vehicle profiles (docs/architecture.md, "Vehicle profiles"): paper.yaml and realistic.yaml, loaded by sim_bridge.config."""
