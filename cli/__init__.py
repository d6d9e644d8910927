"""The `eflux` command line (installed as `eflux_cli`)."""
