"""Data where it lives: inputs and outputs named by URL (``s3://``, ``gs://``, ``az://``, ``https://``).

Tables (CSV, Parquet) and videos are read through **fsspec** (s3fs, gcsfs, adlfs: the ``[cloud]`` extra) —
Parquet by byte ranges, so a worker reads only its row groups; rasters (DEMs, images) through GDAL's virtual
file systems (``/vsis3/``, ``/vsigs/``, ``/vsiaz/``, ``/vsicurl/``) by rasterio, so a COG DEM is read by ranges,
never downloaded whole.  Outputs are written to a local temporary file and uploaded when whole (S3 shows an
object only when its upload completes: a killed job leaves nothing under the final name).

Credentials come only from the standard places (environment, profile files, instance roles) and are never
printed or written.  The endpoint of an S3-compatible store (MinIO, Ceph, a test server) is the standard
``AWS_ENDPOINT_URL``, for every reader and writer: fsspec gets it as the client's endpoint, GDAL as
``AWS_S3_ENDPOINT`` / ``AWS_HTTPS`` / ``AWS_VIRTUAL_HOSTING`` (set from it unless already set).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import tempfile
from urllib.parse import urlsplit

from boresight.errors import InputError

__all__ = [
    "redact",
    "redact_text",
    "url_path",
    "is_url",
    "filesystem",
    "open_input",
    "upload",
    "exists",
    "listing",
    "gdal_path",
    "gdal_env",
    "staged_output",
    "check_writable",
    "raster_name",
    "open_binary",
    "read_bytes",
    "raster_exists",
    "CLOUD_EXTRA",
]

#: the schemes fsspec reads for us, and the package each needs
SCHEMES = {
    "s3": "s3fs",
    "gs": "gcsfs",
    "gcs": "gcsfs",
    "az": "adlfs",
    "abfs": "adlfs",
    "abfss": "adlfs",
    "http": "aiohttp",
    "https": "aiohttp",
}
CLOUD_EXTRA = "pip install 'boresight[cloud]'"


def redact(url) -> str:
    """*url* as it may be shown or stored: without its userinfo (``user:password@``) and its query string (a
    presigned URL's key id and signature, an Azure SAS token) — ``https://host/key.parquet?[query hidden]``.
    Anything that is not a URL comes back as it is."""
    text = str(url)
    if "://" not in text:
        return text
    parts = urlsplit(text)
    netloc = parts.netloc.rsplit("@", 1)[-1]
    hidden = "?[query hidden]" if parts.query else ""
    return f"{parts.scheme}://{netloc}{parts.path}{hidden}"


_URL_IN_TEXT = None


def redact_text(text) -> str:
    """Every URL inside *text* (an error message, a tag) passed through :func:`redact`."""
    global _URL_IN_TEXT
    import re

    if _URL_IN_TEXT is None:
        _URL_IN_TEXT = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://[^\s'\"<>),;]+")
    text = str(text)
    if "://" not in text:
        return text
    return _URL_IN_TEXT.sub(lambda m: redact(m.group(0)), text)


def url_path(path) -> str:
    """The part of *path* that names the object: an http(s) URL without its query string (``?`` there starts
    the query — a presigned URL's —, never a glob); any other path as it is."""
    p = str(path)
    if p.split("://", 1)[0].lower() in ("http", "https"):
        return p.split("?", 1)[0]
    return p


def is_url(path) -> bool:
    """Whether *path* names object storage or the web (``scheme://…`` of :data:`SCHEMES`)."""
    if path is None or isinstance(path, Path):
        return False
    p = str(path)
    return "://" in p and p.split("://", 1)[0].lower() in SCHEMES


def _options(url: str) -> dict:
    # a new client each time: credentials or the endpoint changed in the environment are taken as they are now
    options = {"skip_instance_cache": True}
    scheme = url.split("://", 1)[0].lower()
    if scheme == "s3" and os.environ.get("AWS_ENDPOINT_URL"):
        options["client_kwargs"] = {"endpoint_url": os.environ["AWS_ENDPOINT_URL"]}
    return options


def filesystem(url: str):
    """(fsspec filesystem, path inside it) of *url*; a missing extra is an InputError naming it."""
    scheme = url.split("://", 1)[0].lower()
    try:
        import fsspec

        return fsspec.core.url_to_fs(url, **_options(url))
    except ImportError as exc:
        raise InputError(
            f"{url}: reading {scheme}:// needs the [cloud] extra ({SCHEMES.get(scheme, 'fsspec')}): "
            f"{CLOUD_EXTRA} ({exc.name or exc} is missing)"
        ) from None
    except ValueError as exc:
        raise InputError(f"{url}: not a URL boresight can read ({exc})") from None


@contextlib.contextmanager
def _said(url: str, doing: str):
    """Storage errors as one clear line naming the URL (never the credentials)."""
    shown = redact(url)
    try:
        yield
    except FileNotFoundError:
        raise InputError(f"{shown}: no such object or bucket ({doing})") from None
    except PermissionError as exc:
        raise InputError(
            f"{shown}: access denied ({doing}): check the credentials (environment, profile, role) and the "
            f"bucket's policy ({_reason(exc)})"
        ) from None
    except OSError as exc:
        raise InputError(f"{shown}: {doing} failed ({_reason(exc)})") from None


def _reason(exc) -> str:
    text = str(exc) or type(exc).__name__
    return redact_text(text.splitlines()[0][:200])


def open_input(url: str, mode: str = "rb"):
    """An open file object of *url* (seekable; reads by ranges)."""
    fs, path = filesystem(url)
    with _said(url, "opening it"):
        return fs.open(path, mode)


def exists(url: str) -> bool:
    fs, path = filesystem(url)
    with _said(url, "looking for it"):
        return fs.exists(path)


def listing(url: str, suffixes=()) -> list[str]:
    """The objects of a "directory" URL or a glob, as URLs, sorted; only names ending in *suffixes* if given."""
    fs, path = filesystem(url)
    scheme = url.split("://", 1)[0]
    with _said(url, "listing it"):
        if any(c in url_path(path) for c in "*?[") and scheme.lower() not in ("http", "https"):
            names = fs.glob(path)
        elif fs.isdir(path):
            names = [x for x in fs.ls(path, detail=False) if not fs.isdir(x)]
        else:
            names = [path] if fs.exists(path) else []
    out = sorted(f"{scheme}://{n}" for n in names)
    return [n for n in out if not suffixes or n.lower().endswith(tuple(suffixes))]


def upload(local, url: str) -> None:
    """Put the whole local file at *url* (multipart for large files: the object appears when complete)."""
    fs, path = filesystem(url)
    with _said(url, "uploading"):
        fs.put_file(str(local), path)


def check_writable(url: str) -> None:
    """Refuse before the work starts where *url* cannot be written: a zero-byte probe object beside it is
    written and removed (never under *url* itself, where only a whole output may appear)."""
    import secrets

    fs, path = filesystem(url)
    parent = path.rsplit("/", 1)[0]
    if parent in _WRITABLE:  # once a run a prefix: a job writing many parts probes once
        return
    probe = f"{path}.boresight-write-check-{secrets.token_hex(4)}"
    with _said(url, "checking that it can be written"):
        try:
            fs.pipe_file(probe, b"")
        except NotImplementedError:
            raise InputError(f"{redact(url)}: this kind of URL cannot be written to") from None
    with contextlib.suppress(Exception):
        fs.rm_file(probe)
    _WRITABLE.add(parent)


#: the prefixes this process has found writable (:func:`check_writable`)
_WRITABLE: set = set()


def _abort_uploads(url: str) -> None:
    """Abort the incomplete multipart uploads of *url*'s key (S3), which an interrupted upload leaves billed."""
    fs, path = filesystem(url)
    call = getattr(fs, "call_s3", None)
    if call is None:
        return
    bucket, _, key = path.partition("/")
    with contextlib.suppress(Exception):
        got = call("list_multipart_uploads", Bucket=bucket, Prefix=key)
        for u in got.get("Uploads", []):
            if u.get("Key") == key:
                call("abort_multipart_upload", Bucket=bucket, Key=key, UploadId=u["UploadId"])


@contextlib.contextmanager
def staged_output(url: str, suffix: str = ""):
    """A local temporary path to write; uploaded to *url* when the block completes.  Where *url* cannot be
    written the block never starts (:func:`check_writable`); where the work fails or is interrupted (Ctrl-C,
    SIGTERM) the staged file is removed; where the upload itself fails the finished output is kept, and the
    error says where, an interrupted multipart upload aborted."""
    check_writable(url)  # the extra, the URL and the permission checked before any work
    d = tempfile.mkdtemp(prefix="boresight-upload-")
    # named like atomic_path's temporary files (NAME.partial): a writer that stages its own file under the real
    # suffix (the layers writer) then replaces this one, as it does locally
    local = Path(d) / ("out" + (suffix or Path(urlsplit(url).path).suffix) + ".partial")
    local.touch()  # as a temporary file made by mkstemp: there, empty
    kept = None
    try:
        yield local
        try:
            upload(local, url)
        except BaseException as exc:
            _abort_uploads(url)
            kept = Path(d) / (Path(urlsplit(url).path).name or "output")
            os.replace(local, kept)
            if isinstance(exc, Exception):
                raise InputError(
                    f"{redact(url)}: the upload failed ({_reason(exc)}); the finished output is kept "
                    f"at {kept}"
                ) from None
            raise
    finally:
        if kept is None:
            with contextlib.suppress(OSError):
                local.unlink()
            with contextlib.suppress(OSError):
                os.rmdir(d)


def gdal_env() -> None:
    """GDAL's S3 settings from ``AWS_ENDPOINT_URL`` (unless set already): one setting points the DEM and image
    readers at the same store as the table readers."""
    endpoint = os.environ.get("AWS_ENDPOINT_URL")
    if not endpoint:
        return
    parts = urlsplit(endpoint)
    os.environ.setdefault("AWS_S3_ENDPOINT", parts.netloc + parts.path.rstrip("/"))
    os.environ.setdefault("AWS_HTTPS", "NO" if parts.scheme == "http" else "YES")
    os.environ.setdefault("AWS_VIRTUAL_HOSTING", "FALSE")


_VSI = {"s3": "/vsis3/", "gs": "/vsigs/", "gcs": "/vsigs/", "az": "/vsiaz/", "abfs": "/vsiaz/"}


def gdal_path(url: str) -> str:
    """The GDAL virtual-file-system name of *url* (``s3://b/k`` → ``/vsis3/b/k``; ``https://…`` →
    ``/vsicurl/https://…``), GDAL's S3 settings made first (:func:`gdal_env`)."""
    scheme, rest = url.split("://", 1)
    gdal_env()
    if scheme.lower() in ("http", "https"):
        return "/vsicurl/" + url
    return _VSI[scheme.lower()] + rest


def raster_name(p):
    """What rasterio opens for *p*: the GDAL virtual-file-system name of a URL (:func:`gdal_path`), else a
    local :class:`~pathlib.Path`."""
    if isinstance(p, str) and p.startswith("/vsi"):
        gdal_env()
        return p
    return gdal_path(str(p)) if is_url(p) else Path(p)


def raster_exists(p) -> bool:
    """A local raster exists; a remote one is tried by GDAL itself (which says 403/404 when it opens it)."""
    return str(p).startswith("/vsi") or Path(p).exists()


def open_binary(path):
    """A binary file object of a local path or a URL."""
    return open_input(str(path)) if is_url(path) else open(path, "rb")


def read_bytes(path) -> bytes:
    """The whole content of a local path or a URL."""
    with open_binary(path) as f:
        return f.read()
