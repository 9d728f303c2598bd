"""Interrupting signals noted by the command line's handler (SIGINT, SIGTERM).

The handler raises KeyboardInterrupt, but C++ code (CasADi, Ipopt) can swallow the exception
raised inside it while the computation goes on.  The signal is therefore also noted here: long
computations call :func:`check` between their stages, and the command line prints no result
once a signal is noted.  Library use without the command line's handler notes nothing."""

_noted: list[int] = []


def note(signum: int) -> None:
    _noted.append(signum)


def clear() -> None:
    _noted.clear()


def noted() -> bool:
    """True if an interrupting signal was noted since the command started."""
    return bool(_noted)


def check() -> None:
    """Raise KeyboardInterrupt if a signal was noted (its own exception may have been lost)."""
    if _noted:
        raise KeyboardInterrupt
