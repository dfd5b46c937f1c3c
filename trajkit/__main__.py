"""`python -m trajkit` runs the command-line interface."""

from trajkit.cli import main

main()
