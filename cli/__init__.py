"""The ``nmrf`` command line: thin typer commands over the library."""
