"""Localization of a Dask array chunk by chunk, on any Dask scheduler.

    import smlm, smlm.dask
    movie = smlm.dask.imread("movie.ome.tif", chunk_frames=500)   # or any dask.array
    df = smlm.dask.localize(movie, smlm.Camera.load("camera"), pixel_size=100)
    df = df.compute()                  # or keep it lazy

Each chunk along time becomes a table with the movie's own frame numbers;
the camera maps travel to each worker once (scattered when a
``dask.distributed`` client is active, else one shared graph key). The PSF
width (``psf_fwhm='auto'``, the default) and the one fits at the frame edges use are measured once, on the same frames
a whole-movie run reads, so the result has the same rows as ``smlm
localize`` on the whole movie (its ``id`` column is renumbered on compute).
"""

from __future__ import annotations

import warnings

import numpy as np

from . import _smlm
from ._errors import SmlmValueError

__all__ = ["localize", "imread"]


def _read_frames(path, start, stop, dtype):
    return np.asarray(_smlm.read_movie(path, start, stop), dtype=dtype)


def imread(path, chunk_frames=500):
    """A TIFF movie (or BigTIFF, OME-TIFF, ImageJ stack) as a lazy
    ``dask.array`` of ``chunk_frames`` frames per chunk, each read where it
    is computed: the path travels to the workers (which must see the file,
    e.g. on a shared file system), not the pixels. uint16 movies stay
    uint16, others become float32 (ADU).

    (tifffile's ``imread(…, aszarr=True)`` store holds a lock and cannot be
    sent to ``dask.distributed`` worker processes.)
    """
    import dask
    import dask.array as da

    path = str(path)
    n, h, w, dtype = _smlm._movie_info(path)
    if not chunk_frames >= 1:
        raise SmlmValueError(f"chunk_frames must be at least 1, got {chunk_frames}")
    read = dask.delayed(_read_frames, pure=True)
    parts = [
        da.from_delayed(read(path, i, min(i + chunk_frames, n), dtype), shape=(min(i + chunk_frames, n) - i, h, w), dtype=dtype)
        for i in range(0, n, chunk_frames)
    ]
    if not parts:
        raise SmlmValueError(f"{path} has no frames")
    return da.concatenate(parts, axis=0)


def _chunk_table(block, camera, pixel_size, offset, width, options):
    """One chunk's table as a pandas DataFrame (frames 1-based, global)."""
    import pandas as pd

    block = np.asarray(block)
    kw = dict(options)
    edge, psf_sigma = width
    if edge is None:
        kw["_edge_sigma_free"] = True
    else:
        kw["_edge_sigma"] = float(edge)
    if psf_sigma is not None:
        kw["_psf_sigma_px"] = float(psf_sigma)
    t = _smlm.localize(block, camera, pixel_size, None, _frame_offset=int(offset), **kw)
    return pd.DataFrame(t.to_dict())


def _meta(options, pixel_size):
    """An empty DataFrame with the columns (and dtypes) a chunk's table has
    (those of a run on one blank frame with the same options)."""
    import pandas as pd

    cam = _smlm.Camera.uniform(16, 16, 100.0, 1.5, 0.5)
    empty = np.full((1, 16, 16), 100, dtype=np.uint16)
    kw = {k: v for k, v in options.items() if k not in ("roi_origin",)}
    t = _smlm.localize(empty, cam, pixel_size, None, _edge_sigma_free=True, **kw)
    return pd.DataFrame(t.to_dict()).iloc[0:0]


def localize(array, camera, pixel_size, compute=False, **options):
    """Localizes a ``dask.array`` (frames × rows × columns, chunked along
    frames only) with ``camera`` (an :class:`smlm.Camera` or a camera
    directory) at ``pixel_size`` nm; ``options`` as for
    :func:`smlm.localize` (one thread per task is the default here:
    ``threads=`` overrides it).

    Returns a lazy ``dask.dataframe`` (``compute=True``: a pandas DataFrame
    with ``id`` renumbered 1…n in frame order).
    """
    import dask
    import dask.array as da
    import dask.dataframe as dd

    if not isinstance(array, da.Array):
        raise SmlmValueError(f"smlm.dask.localize takes a dask.array, got {type(array).__name__}: use smlm.localize for numpy arrays")
    if array.ndim != 3:
        raise SmlmValueError(f"the movie must be 3-D (frames × rows × columns), got {array.ndim}-D")
    if len(array.chunks[1]) != 1 or len(array.chunks[2]) != 1:
        raise SmlmValueError(
            f"the movie is chunked across rows or columns (chunks {array.chunksize}): chunk it along frames only, "
            f"e.g. array.rechunk({{0: 'auto', 1: -1, 2: -1}})"
        )
    for k in ("background",):
        v = str(options.get(k, "constant"))
        if v.startswith("temporal"):
            raise SmlmValueError("a temporal background spans chunks: localize with smlm.localize or the CLI, or use background='constant'/'plane'")
    if not isinstance(camera, _smlm.Camera):
        camera = _smlm.Camera.load(camera)
    options = dict(options)
    options.setdefault("threads", 1)
    n = array.shape[0]
    # The PSF's width (unless psf_fwhm= gives it) and edge fits' σ, from
    # the frames a whole-movie run measures them on.
    idx = _smlm._edge_sigma_frames(n)
    sample = np.asarray(array[idx].compute()) if idx else None
    edge, psf_sigma, warns = _smlm._psf_width(sample, n, camera, float(pixel_size), **options) if idx else (None, None, [])
    for w in warns:
        warnings.warn(w, UserWarning, stacklevel=2)
    width = (edge, psf_sigma)

    try:
        from distributed import default_client

        cam = default_client().scatter(camera, broadcast=True)
    except (ImportError, ValueError):
        cam = dask.delayed(camera, pure=True)

    offsets = np.concatenate([[0], np.cumsum(array.chunks[0])[:-1]])
    blocks = array.to_delayed().ravel()
    part = dask.delayed(_chunk_table, pure=True)
    parts = [part(b, cam, float(pixel_size), int(o), width, options) for b, o in zip(blocks, offsets)]
    df = dd.from_delayed(parts, meta=_meta(options, float(pixel_size)), verify_meta=False)
    if not compute:
        return df
    # Chunks are contiguous runs of frames, in order: their rows in order
    # are the rows of one run over the whole movie.
    out = df.compute().reset_index(drop=True)
    if "id" in out:
        out["id"] = np.arange(1, len(out) + 1, dtype=np.int64)
    return out
