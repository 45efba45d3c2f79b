"""Every `mrc` command; importing this package registers them on the app."""

from mrc_cli.commands import bus_tools, demo, router, schema

__all__ = ["bus_tools", "demo", "router", "schema"]
