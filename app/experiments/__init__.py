"""Reference experiments as plain functions (no click): the CLI's `hazardnav experiment ...`
commands are thin shells over these, and tests call them directly."""
