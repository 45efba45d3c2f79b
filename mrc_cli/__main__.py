"""`python -m mrc_cli` runs the `mrc` command line."""

from mrc_cli.app import main

main()
