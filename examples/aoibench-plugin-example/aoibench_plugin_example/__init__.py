"""An example aoibench solver plugin (see docs/plugins.md)."""
