"""What is learned: presets and RunConfig, the agent (Algorithm 1), networks, replay buffer,
environments."""
