"""Built-in job files (``twin job NAME``)."""
