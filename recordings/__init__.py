"""MCAP recordings of EFLUX runs (installed as `eflux_recordings`): the recorder is an
observer plugin that writes every event, and the reader reads them back, also from a
file whose writer was killed."""
