"""Callbacks that cannot crash the browser: any exception becomes a notification.

Our own errors (HazardnavError) carry a sentence meant for the user and are shown as-is; a
VersionConflict gets its own title because the page then reloads the row. Anything else is a
bug: it is logged with its traceback and shown as "Internal error" with the exception text.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import Callable
from typing import Any

from labeling.errors import HazardnavError, VersionConflict

log = logging.getLogger("hazardnav.ui")


def notify(client, title: str, body: str, colour: str = "blue", seconds: float | None = 6.0) -> None:
    """Show a notification in one browser; never raises (the client may have gone)."""
    try:
        client.add_notification(title=title, body=body, color=colour, auto_close_seconds=seconds)
    except Exception:  # noqa: BLE001 - a closed connection must not break the caller
        log.debug("notification to a gone client dropped: %s", title)


def report(client, exc: BaseException, on_conflict: Callable[[], None] | None = None) -> None:
    if isinstance(exc, VersionConflict):
        notify(client, "Conflict: someone else changed this first", f"{exc} Reloaded.", "orange")
        if on_conflict is not None:
            try:
                on_conflict()
            except Exception:  # noqa: BLE001
                log.exception("reload after conflict failed")
    elif isinstance(exc, HazardnavError):
        notify(client, "Could not do that", str(exc), "red")
    else:
        log.exception("UI callback failed", exc_info=exc)
        notify(client, "Internal error", f"{type(exc).__name__}: {exc}", "red", seconds=12.0)


def guarded(client, on_conflict: Callable[[], None] | None = None):
    """Decorator for a viser callback (plain or async) bound to one client."""

    def deco(fn: Callable[..., Any]) -> Callable[..., Any]:
        if asyncio.iscoroutinefunction(fn):

            @functools.wraps(fn)
            async def awrapper(*args, **kwargs):
                try:
                    return await fn(*args, **kwargs)
                except Exception as e:  # noqa: BLE001 - the point of this wrapper
                    report(client, e, on_conflict)

            return awrapper

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as e:  # noqa: BLE001
                report(client, e, on_conflict)

        return wrapper

    return deco
