"""How the plug-ins refuse: an unknown keyword in Python's own wording (the host libraries' tests
match it), and a missing optional extra with the ``pip`` line that installs it."""

from __future__ import annotations

from collections.abc import Iterable


class UnknownKeywordError(TypeError, ValueError):
    """A keyword a plug-in class does not take: a ``TypeError``, as Python (and so SB3's and
    TorchRL's own classes) raise for one, and a ``ValueError``, as the SB3 buffer first raised."""


def unknown_keyword_message(
    cls: str, unknown: list[str], valid: Iterable[str], besides: str | None = "SB3's"
) -> str:
    """Python's own wording for an unknown keyword, then the keywords ``cls`` takes (``besides``:
    whose keywords it takes too, or ``None``)."""
    more = f" (and {', '.join(map(repr, unknown[1:]))})" if len(unknown) > 1 else ""
    takes = f"the keywords it takes besides {besides} are" if besides else "the keywords it takes are"
    python = f"{cls}.__init__() got an unexpected keyword argument {unknown[0]!r}{more}"
    return f"{python}; {takes} {', '.join(valid)}"


def check_keywords(
    cls: str, given: Iterable[str], valid: tuple[str, ...], besides: str | None = "SB3's"
) -> None:
    """:class:`UnknownKeywordError` naming the keywords of ``given`` not in ``valid`` (sorted)."""
    unknown = sorted(set(given) - set(valid))
    if unknown:
        raise UnknownKeywordError(unknown_keyword_message(cls, unknown, valid, besides))


def missing_extra(module: str, library: str, extra: str, exc: ImportError) -> ImportError:
    """The ``ImportError`` a plug-in raises when its library (an optional extra) is missing."""
    return ImportError(
        f"{module} needs {library}, an optional extra: pip install mapreplay[{extra}]  (import failed: {exc})"
    )
