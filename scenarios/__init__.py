"""Built-in scenarios (installed as `eflux_scenarios`): pass a name such as
`corridor-0.7-square` wherever a scenario file is expected."""
