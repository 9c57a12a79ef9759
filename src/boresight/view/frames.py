"""The workbench's pictures: a video's frames decoded on demand (by GOP, cached), or still images by row.

:class:`VideoFrames` opens the video once, reads its packet index once (presentation times and key frames,
no frame decoded), and decodes a frame by seeking to the key frame that starts its group of pictures and
decoding forward; the frames passed on the way are kept (as the decoder's pictures, converted to RGB only
when shown; a few GOPs' worth, least recently used first out), so stepping forward or back inside a GOP decodes nothing and a random seek decodes
at most one GOP.  Frame *k* is the *k*-th frame in display order — the ``frame_index`` of ``boresight klv
--at frames`` and of :func:`boresight.io.video.decode_frame`.

:class:`StillFrames` serves one image per frames-table row (an ``image`` column, as ``boresight ortho``).
Both give JPEG bytes, cached once encoded.
"""

from __future__ import annotations

from collections import OrderedDict
import io
import threading

import numpy as np

from boresight.errors import FileFormatError, InputError

__all__ = ["VideoFrames", "StillFrames", "jpeg"]

#: JPEG quality of the frames sent to the page
JPEG_QUALITY = 88


def jpeg(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """An RGB (or grey) uint8 array as JPEG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def png(image: np.ndarray) -> bytes:
    """A grey or RGB uint8 array as PNG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


class _Lru:
    def __init__(self, limit: int):
        self.limit, self.items = limit, OrderedDict()

    def get(self, key):
        value = self.items.get(key)
        if value is not None:
            self.items.move_to_end(key)
        return value

    def put(self, key, value):
        self.items[key] = value
        self.items.move_to_end(key)
        while len(self.items) > self.limit:
            self.items.popitem(last=False)


class _ByteLru(_Lru):
    """An LRU bounded in items and in bytes (*size* gives an item's); the newest item is kept whatever its
    size."""

    def __init__(self, limit: int, limit_bytes: int, size):
        super().__init__(limit)
        self.limit_bytes, self.size, self.bytes = int(limit_bytes), size, 0

    def put(self, key, value):
        old = self.items.pop(key, None)
        if old is not None:
            self.bytes -= self.size(old)
        self.items[key] = value
        self.bytes += self.size(value)
        while (self.bytes > self.limit_bytes or len(self.items) > self.limit) and len(
            self.items
        ) > 1:
            _, gone = self.items.popitem(last=False)
            self.bytes -= self.size(gone)


def picture_bytes(frame) -> int:
    """What a decoded picture holds in memory (its planes' buffers)."""
    return int(sum(p.buffer_size for p in frame.planes))


#: the decoded pictures a video's frames keep, by default (``boresight view --cache-mb``)
CACHE_MB = 256


class _Pictures:
    """What both sources share: JPEG bytes of a frame, encoded once and cached."""

    _jpegs: _Lru
    _cache_lock: threading.Lock

    def rgb(self, k: int) -> np.ndarray:  # pragma: no cover - each source's own
        raise NotImplementedError

    def jpeg(self, k: int) -> bytes:
        """Frame *k* as JPEG bytes (cached)."""
        with self._cache_lock:
            got = self._jpegs.get(k)
        if got is None:
            got = jpeg(self.rgb(k))
            with self._cache_lock:
                self._jpegs.put(k, got)
        return got


class VideoFrames(_Pictures):
    """The frames of a video's first video stream, decoded on demand (see the module docstring)."""

    def __init__(self, path, gop_cache: int = 4, jpeg_cache: int = 256, cache_mb: float = CACHE_MB):
        from boresight.io.video import container_start_s, open_media

        self.path = str(path)
        self._lock = threading.Lock()
        self._container = open_media(path)
        if not self._container.streams.video:
            self._container.close()
            raise InputError(f"{path}: no video stream to show")
        self._stream = self._container.streams.video[0]
        self._start = container_start_s(self._container)
        times, keys = self._index()
        if times.size == 0:
            raise InputError(f"{path}: the video stream has no frames")
        self.times = times
        #: display-order index of each GOP's first frame (its key frame)
        self.gop_starts = np.unique(np.searchsorted(times, keys - 1e-6).clip(0, times.size - 1))
        if self.gop_starts.size == 0 or self.gop_starts[0] != 0:
            self.gop_starts = np.unique(np.r_[0, self.gop_starts])
        self.width, self.height = (
            self._stream.codec_context.width,
            self._stream.codec_context.height,
        )
        # up to *gop_cache* GOPs of decoded pictures, and never more than *cache_mb*: a video with one key
        # frame in 400 took a frame-count bound from 251 to 820 MB (an intra-refresh stream, unbounded)
        self.cache_bytes = int(cache_mb * 1e6)
        frames = gop_cache * max(1, int(np.max(np.diff(np.r_[self.gop_starts, times.size]))))
        self._pictures = _ByteLru(frames, self.cache_bytes, picture_bytes)
        self._jpegs = _Lru(jpeg_cache)
        self._cache_lock = threading.Lock()
        self._decoder = None  # (iterator, index of the next frame it gives)

    def __len__(self) -> int:
        return int(self.times.size)

    def _index(self):
        import av

        from boresight.io.video import field_pairs

        c = self._container
        pts, keys = [], []
        pairs = field_pairs(self._stream)  # a field-coded H.264 picture is two packets: one frame
        try:
            for pkt in c.demux(self._stream):
                if not pkt.size:
                    continue
                if pairs is not None and pairs.second_field(pkt):
                    continue
                t = pkt.pts if pkt.pts is not None else pkt.dts
                if t is None:
                    continue
                s = float(t * (pkt.time_base or self._stream.time_base)) - self._start
                pts.append(s)
                if pkt.is_keyframe:
                    keys.append(s)
        except (av.error.FFmpegError, IndexError):
            pass  # what was indexed is what is shown; the rest is said by the frames table's gaps
        c.seek(0)
        return np.unique(np.asarray(pts, dtype=float)), np.unique(np.asarray(keys, dtype=float))

    def _gop(self, k: int) -> int:
        return int(self.gop_starts[np.searchsorted(self.gop_starts, k, side="right") - 1])

    def _decode_from(self, start: int):
        """A decoder positioned at frame *start* (a GOP's first frame), that frame cached.  MPEG-TS seeks by
        time stamp and may land a GOP late: then it seeks further back (0.5 s, 2 s, 8 s early, the start)."""
        import av

        tb = self._stream.time_base
        target = self.times[start]
        for lead in (0.0, 0.5, 2.0, 8.0, None):
            if lead is None or target - lead <= 0 or not tb:
                self._container.seek(0)
                lead = None
            else:
                self._container.seek(
                    int((target - lead + self._start) / tb),
                    stream=self._stream,
                    backward=True,
                    any_frame=False,
                )
            it = self._container.decode(self._stream)
            for frame in it:
                if frame.time is None:
                    continue
                k = self._index_of(frame)
                if k > start and lead is not None:
                    break  # landed late: further back
                self._pictures.put(k, frame)
                if k >= start:
                    return it, k + 1
            if lead is None:
                break
        raise av.error.EOFError(0, "end of stream")

    def _index_of(self, frame) -> int:
        t = float(frame.time) - self._start
        return int(np.searchsorted(self.times, t - 1e-4))

    def rgb(self, k: int) -> np.ndarray:
        """Frame *k* as an RGB array (H, W, 3)."""
        if not 0 <= k < len(self):
            raise InputError(f"frame {k}: the video has frames 0…{len(self) - 1}")
        with self._lock:
            got = self._pictures.get(k)
            if got is not None:
                return got.to_ndarray(format="rgb24")
            import av

            try:
                if self._decoder is None or not (self._gop(k) <= self._decoder[1] <= k):
                    self._decoder = self._decode_from(self._gop(k))
                it, nxt = self._decoder
                got = self._pictures.get(k)
                while got is None:
                    frame = next(it)
                    if frame.time is None:
                        continue
                    nxt = self._index_of(frame)
                    self._pictures.put(nxt, frame)
                    nxt += 1
                    self._decoder = (it, nxt)
                    if nxt > k:
                        got = self._pictures.get(k)
                        if got is None:
                            break
            except (StopIteration, av.error.FFmpegError) as exc:
                self._decoder = None
                raise FileFormatError(
                    f"{self.path}: frame {k} could not be decoded ({exc or 'end'})"
                ) from None
            if got is None:
                self._decoder = None
                raise FileFormatError(f"{self.path}: frame {k} could not be decoded")
            return got.to_ndarray(format="rgb24")

    def close(self):
        with self._lock:
            self._container.close()


class StillFrames(_Pictures):
    """One image per frames-table row (paths resolved as ``boresight ortho`` resolves its ``image`` column)."""

    def __init__(self, paths: list, jpeg_cache: int = 64):
        self.paths = list(paths)
        self._jpegs = _Lru(jpeg_cache)
        self._cache_lock = threading.Lock()
        self.width = self.height = None
        if self.paths:
            self.height, self.width = self.rgb(0).shape[:2]

    def __len__(self) -> int:
        return len(self.paths)

    def rgb(self, k: int) -> np.ndarray:
        from boresight.io.images import read_image

        if not 0 <= k < len(self):
            raise InputError(f"frame {k}: there are frames 0…{len(self) - 1}")
        kind, src = self.paths[k]
        if kind != "image":
            raise InputError(src)
        bands = read_image(src)[0]
        img = np.moveaxis(np.asarray(bands), 0, -1) if bands.ndim == 3 else bands
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        if (
            img.dtype != np.uint8
        ):  # 16-bit or float imagery: stretched to the 2–98 % range for display
            lo, hi = np.nanpercentile(img, [2, 98])
            img = np.clip((img - lo) / max(hi - lo, 1e-12) * 255, 0, 255).astype(np.uint8)
        return img[..., :3] if img.ndim == 3 else img

    def close(self):
        pass
