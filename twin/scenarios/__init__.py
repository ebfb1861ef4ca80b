"""Built-in scenarios (TOML), loaded by ``twin.model.scenario``."""
