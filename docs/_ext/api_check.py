"""Sphinx extension: the API reference lists exactly what ``fenicsx_mpm.__all__`` exports.

The names under the ``autosummary`` directives of ``docs/api.md`` are compared with
``__all__`` (less ``__version__``) when the build starts; a name missing from the page or
listed there without being exported is a warning, i.e. an error under ``-W``.
"""

import re
from pathlib import Path

from sphinx.util import logging

API_PAGE = Path(__file__).resolve().parents[1] / "api.md"
logger = logging.getLogger(__name__)


def listed_names(text: str) -> set[str]:
    """Names in the autosummary blocks of ``text`` (indented lines without a colon)."""
    names: set[str] = set()
    for block in re.split(r"\.\. autosummary::", text)[1:]:
        for line in block.splitlines()[1:]:
            stripped = line.strip()
            if not stripped or stripped.startswith(":"):
                continue
            if not line.startswith("   "):
                break
            names.add(stripped)
    return names


def _check(app) -> None:
    import fenicsx_mpm

    exported = set(fenicsx_mpm.__all__) - {"__version__"}
    listed = listed_names(API_PAGE.read_text())
    for name in sorted(exported - listed):
        logger.warning("api.md: %s is in fenicsx_mpm.__all__ but not in the API reference", name)
    for name in sorted(listed - exported):
        logger.warning("api.md: %s is listed but not in fenicsx_mpm.__all__", name)


def setup(app):
    """Register the check."""
    app.connect("builder-inited", _check)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
