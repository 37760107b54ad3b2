"""Structured (one JSON object per line) logging for the service and its worker.

:func:`configure_logging` makes the process's log output one format: with ``json_logs``
every line written to stderr is a JSON object, whoever writes it: the ``gfm_service``
loggers, uvicorn's (``uvicorn.error``: start-up, shutdown, bind errors), Python
``warnings`` (``logging.captureWarnings``: a ``DeprecationWarning`` at import becomes a
``py.warnings`` record), other libraries' loggers (through the root logger) and the stream
handlers libraries install themselves (torch's ``torch._logging`` handlers, e.g. the ONNX
exporter's ``torchvision is not installed`` warnings, are given this formatter).
"""

from __future__ import annotations

import json
import logging
import sys
import time

__all__ = ["JsonFormatter", "PLAIN_FORMAT", "configure_logging"]

_STD = set(vars(logging.makeLogRecord({}))) | {"message", "asctime"}
_DROP = {"color_message"}  # uvicorn's ANSI-coloured copy of the message

PLAIN_FORMAT = "%(asctime)s %(levelname)s %(name)s %(message)s"
"""The line format of ``--plain-logs`` (``log_json`` off)."""

UVICORN_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi")

_MARK = "_gfm_service_handler"  # set on the handlers installed here, so a reconfiguration replaces them


class JsonFormatter(logging.Formatter):
    """``{"ts", "level", "logger", "msg", ...extra fields}`` per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, object] = {
            "ts": round(record.created, 3),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage().rstrip("\n"),  # a captured warning ends with one
        }
        for key, value in vars(record).items():
            if key not in _STD and key not in _DROP and not key.startswith("_"):
                doc[key] = value
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc, default=str)


def _is_console(handler: logging.Handler) -> bool:
    stream = getattr(handler, "stream", None)
    return type(handler) is logging.StreamHandler and stream is not None and any(
        stream is s for s in (sys.stderr, sys.stdout, sys.__stderr__, sys.__stdout__)
    )


def configure_logging(level: str = "INFO", json_logs: bool = True) -> logging.Handler:
    """Route the process's logs to stderr, JSON lines unless ``json_logs`` is off.

    * ``gfm_service.*`` at ``level``;
    * uvicorn's loggers at ``level`` through the same handler (no access log of uvicorn's:
      ``gfm_service.access`` logs each request);
    * everything else through the root logger (at its own level, WARNING by default),
      including Python warnings (``logging.captureWarnings(True)``);
    * console stream handlers other libraries installed on their loggers (torch's) keep
      their logger and level but get this formatter.

    Calling it again replaces what an earlier call installed. Returns the handler.
    """
    handler = logging.StreamHandler(sys.stderr)
    formatter: logging.Formatter = JsonFormatter() if json_logs else logging.Formatter(PLAIN_FORMAT)
    handler.setFormatter(formatter)
    setattr(handler, _MARK, True)
    logging.Formatter.converter = time.gmtime

    root = logging.getLogger()
    root.handlers[:] = [h for h in root.handlers if not getattr(h, _MARK, False)] + [handler]

    service = logging.getLogger("gfm_service")
    service.handlers[:] = [handler]
    service.setLevel(level.upper())
    service.propagate = False

    uvicorn = logging.getLogger("uvicorn")
    uvicorn.handlers[:] = [handler]
    uvicorn.setLevel(level.upper())
    uvicorn.propagate = False
    for name in UVICORN_LOGGERS[1:]:
        child = logging.getLogger(name)
        child.handlers[:] = []
        child.setLevel(logging.NOTSET)
        child.propagate = True

    logging.captureWarnings(True)

    for logger in [root, *logging.Logger.manager.loggerDict.values()]:
        if not isinstance(logger, logging.Logger):
            continue  # a PlaceHolder
        for h in logger.handlers:
            if h is not handler and not getattr(h, _MARK, False) and _is_console(h):
                h.setFormatter(formatter)
    _format_torch_logs(formatter)
    return handler


def _format_torch_logs(formatter: logging.Formatter) -> None:
    """Handlers torch creates later (``torch._logging.set_logs``) get ``formatter`` too."""
    internal = sys.modules.get("torch._logging._internal")
    if internal is not None and hasattr(internal, "DEFAULT_FORMATTER"):
        internal.DEFAULT_FORMATTER = formatter
