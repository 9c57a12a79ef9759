"""Readers and writers: the only layer that knows file formats (docs/model.md §13)."""

from boresight.io.csv_blocks import RowError
from boresight.io.frames_csv import frames_from_table, read_frames_csv
from boresight.io.observations_csv import read_observations_csv
from boresight.io.sensor_toml import read_sensor, sensor_from_dict, sensor_to_dict, write_sensor

__all__ = [
    "RowError",
    "frames_from_table",
    "read_frames_csv",
    "read_observations_csv",
    "read_sensor",
    "sensor_from_dict",
    "sensor_to_dict",
    "write_sensor",
]
