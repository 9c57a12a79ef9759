"""Readers and writers: the only layer that knows file formats (docs/model.md §13)."""

from boresight._lazy import lazy_names

#: public name → the module that holds it (imported on first use: a module of this package imported on its own —
#: boresight.io.remote, boresight.io.plain_csv — does not import pandas through this one)
_WHERE = {
    "RowError": "csv_blocks",
    "frames_from_table": "frames_csv",
    "read_frames_csv": "frames_csv",
    "read_observations_csv": "observations_csv",
    "read_sensor": "sensor_toml",
    "sensor_from_dict": "sensor_toml",
    "sensor_to_dict": "sensor_toml",
    "write_sensor": "sensor_toml",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_names("boresight.io", _WHERE, globals())
