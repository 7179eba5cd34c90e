"""Vehicle profiles (DESIGN.md section 6): paper.yaml and realistic.yaml, loaded by sim_bridge.config."""
