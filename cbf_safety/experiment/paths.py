"""Where the experiment's files are: the bundled bags, and new folders for results."""

from __future__ import annotations

import time
from pathlib import Path

from cbf_safety.core.errors import BadInputError

PACKAGE = 'cbf_safety'


def bundled_bag(name: str = 'walk_around') -> Path:
    """Return a bag shipped with the package: the source tree's bags/, else share/cbf_safety/.

    The source tree comes first so that a checkout runs on its own bags; a colcon or pip
    install has only the installed copy (``share/cbf_safety/bags``, found through the
    ament index).

    Raises:
        BadInputError: The bag is in neither place (the message lists where it looked).
    """
    candidates = [Path(__file__).resolve().parents[2] / 'bags' / name]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'bags' / name)
    except Exception:  # not in an ament index (a plain checkout): the source tree is enough
        pass
    for path in candidates:
        if (path / 'metadata.yaml').is_file():
            return path
    raise BadInputError(f'bundled bag {name!r} not found (looked in '
                        f'{", ".join(str(c) for c in candidates)})')


def default_out(kind: str, name: str) -> Path:
    """Return a new folder under ./runs/ named for the command, the input and the time."""
    stamp = time.strftime('%Y%m%d-%H%M%S')
    base = Path('runs') / f'{kind}-{name}-{stamp}'
    path, k = base, 1
    while path.exists():
        path, k = Path(f'{base}-{k}'), k + 1
    return path
