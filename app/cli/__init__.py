"""The `hazardnav` command line: a thin shell over the library.

Each module in this package adds its commands through `register(cli)`; `main.py` finds them,
so adding a command never means editing a shared file.
"""
