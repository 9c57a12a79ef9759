"""The jobs every front-end runs: the command line (``boresight.cli``), a live stream, the workbench.

Each job is a plain function or a small frozen object over the public API — no click, no printing: errors are
exceptions (:class:`~boresight.errors.OptionError` names the option a front-end shows), per-row problems are
returned as row errors, warnings are :class:`~boresight.errors.BoresightWarning`, progress is the caller's.
The numbers are the same whichever front-end calls them, by construction.

- :mod:`~boresight.pipeline.surface` — :func:`surface_from` (``--dem``/``--height``/``--height-from``),
  :class:`Surface`;
- :mod:`~boresight.pipeline.locate` — :class:`LocateJob`, :func:`locate_chunk`, :func:`located_chunks`, parts;
- :mod:`~boresight.pipeline.inputs` — :func:`trajectory_poses`, :func:`read_observations`;
- :mod:`~boresight.pipeline.execution` — :func:`ordered_map`, :func:`prefetch` (serial or Dask);
- :mod:`~boresight.pipeline.klv` — :class:`KlvConversion`, :class:`KlvOptions` (``boresight klv``) and
  :func:`video_frames` (a video's KLV → its frames table, one call);
- :mod:`~boresight.pipeline.project` — :class:`ProjectJob`, :func:`project_chunk`;
- :mod:`~boresight.pipeline.remux` — :class:`PacketRewriter`, :func:`remux` (``boresight remux``).
"""

from boresight._lazy import lazy_names

#: public name → the module that holds it (imported on first use: ``boresight.pipeline.execution`` stays light)
_WHERE = {
    "ordered_map": "execution",
    "prefetch": "execution",
    "read_observations": "inputs",
    "trajectory_poses": "inputs",
    "DemCoverage": "locate",
    "LocatedChunk": "locate",
    "LocateJob": "locate",
    "locate_chunk": "locate",
    "located_chunks": "locate",
    "Surface": "surface",
    "surface_from": "surface",
    "KlvConversion": "klv",
    "KlvOptions": "klv",
    "video_frames": "klv",
    "ProjectJob": "project",
    "project_chunk": "project",
    "PacketRewriter": "remux",
    "remux": "remux",
}

__all__ = list(_WHERE)


__getattr__, __dir__ = lazy_names("boresight.pipeline", _WHERE, globals())
