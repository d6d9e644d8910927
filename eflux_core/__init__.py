"""EFLUX: elastic multi-robot formation navigation.

The core package holds the problem model, the stage hook specifications, the plugin
registry, the event bus and the planning pipeline (the paper's Algorithm 1). Heavy
numerical dependencies (CasADi, OMPL, Zenoh, the Anthropic SDK) are imported only by
the plugins that use them, so importing this package stays cheap.
"""

__version__ = "0.1.0"
