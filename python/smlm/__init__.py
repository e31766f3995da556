"""smlm: single-molecule localization for sCMOS cameras (Lin et al., Opt.
Express 2017), from Python.

    import smlm
    cam = smlm.Camera.load("camera")            # or Camera.from_dark(frames, gain=0.5)
    table = smlm.localize(movie, cam, pixel_size=100, estimator="mle")
    df = table.to_pandas()                       # columns "x [nm]", "y [nm]", …
    table.write("locs.hdf5")                     # .csv, .hdf5 (Picasso), .parquet

``movie`` is a numpy array (frames × rows × columns, any integer or float
dtype; a uint16 C-contiguous movie is read in place), an iterable of 2-D
frames, or a TIFF path. Every option of ``smlm localize`` is a keyword
argument in snake_case (``threshold=4``, ``roi_origin=(64, 0)``,
``uncorrected=True``, ``multi_emitter=True``, …). ``smlm.dask.localize``
runs the same on a Dask array, chunk by chunk, on any Dask cluster.
"""

from ._errors import SmlmError, SmlmFileNotFoundError, SmlmValueError
from ._smlm import Camera, Table, __version__, crlb, read_movie, read_table, rerun, simulate
from ._smlm import localize as _localize

__all__ = [
    "Camera",
    "Table",
    "SmlmError",
    "SmlmValueError",
    "SmlmFileNotFoundError",
    "localize",
    "read_table",
    "rerun",
    "read_movie",
    "simulate",
    "crlb",
    "__version__",
]


def _tqdm_progress():
    """A progress callback drawing a tqdm bar (None without tqdm)."""
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is optional
        return None, None
    bar = tqdm(unit="frame", desc="localize")

    def cb(done, total, locs):
        if bar.total != total:
            bar.total = total
        bar.n = done
        bar.set_postfix(localizations=locs, refresh=False)
        bar.refresh()

    return cb, bar


def localize(movie, camera, pixel_size=None, progress=None, **options):
    """Localizes the molecules of ``movie`` with ``camera`` (an
    :class:`smlm.Camera` or a camera directory's path) at ``pixel_size``
    nm (may be omitted for a TIFF whose run record or metadata give it).

    ``options`` are ``smlm localize``'s options by their long names in
    snake_case, e.g. ``threshold=5``, ``estimator="wls"``,
    ``background="temporal:50"``, ``psf="psf.toml"``,
    ``multi_emitter=True``, ``roi_origin=(x, y)``, ``uncorrected=True``,
    ``threads=2``.

    ``progress``: ``True`` draws a tqdm bar (when tqdm is installed), or a
    callable ``progress(frames_done, frames_total, localizations)`` is
    called a few times a second. Ctrl-C stops the run (KeyboardInterrupt).

    Returns an :class:`smlm.Table`; ``table.summary`` has the run's figures.
    """
    bar = None
    if progress is True:
        progress, bar = _tqdm_progress()
    elif progress is False:
        progress = None
    try:
        return _localize(movie, camera, pixel_size, progress, **options)
    finally:
        if bar is not None:
            bar.close()
