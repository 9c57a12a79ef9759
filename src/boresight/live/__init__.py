"""``boresight live``: MISB ST 0601 over the network as it flies → located targets with their error → TAK.

- :mod:`~boresight.live.source` — the stream (UDP unicast/multicast, TCP, RTP, a file replayed at its own
  pace, stdin) demuxed by PyAV, reopened with backoff and jitter after a timeout or a sender restart;
- :mod:`~boresight.live.locator` — each KLV packet through the batch pipeline (``boresight.klv.st0601`` →
  ``boresight.klv.frames`` → :func:`boresight.pipeline.locate_chunk`): frame centre, corners, VMTI
  detections with CE90/LE90, and the consistency monitor against the KLV's own frame centre;
- :mod:`~boresight.live.cot` — Cursor-on-Target events (platform, SPI, footprint, VMTI targets);
- :mod:`~boresight.live.outputs` — destinations (``udp://``, ``tcp://``), each on its own thread behind a
  bounded queue that drops the oldest, and the durable log (CSV appended and flushed every ≤ 0.5 s);
- :mod:`~boresight.live.service` — the threads together, the status figures, a clean stop.
"""
