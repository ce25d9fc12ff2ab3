"""The ``rcci-cosim`` command line: one module per subcommand over the library API (see main.py)."""
