from typing import Any, Optional, Union

from ._errors import SmlmError as SmlmError, SmlmFileNotFoundError as SmlmFileNotFoundError, SmlmValueError as SmlmValueError
from ._smlm import (
    Camera as Camera,
    Movie,
    PathLike,
    Progress,
    Table as Table,
    __version__ as __version__,
    crlb as crlb,
    read_movie as read_movie,
    read_table as read_table,
    rerun as rerun,
    simulate as simulate,
)

def localize(
    movie: Movie,
    camera: Union[Camera, PathLike],
    pixel_size: Optional[float] = None,
    progress: Union[None, bool, Progress] = None,
    **options: Any,
) -> Table: ...
