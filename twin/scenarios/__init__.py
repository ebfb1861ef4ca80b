"""Built-in scenarios (TOML), loaded by ``twin.scenario``."""
