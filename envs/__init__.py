def register_envs() -> None:
    """Placeholder until the env lands."""
