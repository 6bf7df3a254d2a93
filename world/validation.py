"""The one validation layer for everything that crosses a boundary: REST bodies and queries, MCP tool arguments,
zenoh message text, scenario files. It lives in ``world`` (the package that imports nothing of ours) so that
every layer that meets outside input can use it: ``server``, ``tools``, ``drone_link`` and ``sim``.

The rules, and the types that carry them (use these instead of bare ``float`` / ``int`` / ``str`` in a model a
client fills in):

- ``FINITE``: a model config with ``allow_inf_nan=False`` and ``extra="forbid"``; NaN, ±inf (also as the strings
  "NaN" / "Infinity") and unknown fields are refused, whatever the transport.
- ``Seed``: the seeds the world, the planners and torch accept (0 … 2^31-1): a larger one would be refused deep
  inside a planner and silently fall back to A*.
- ``SqlInt``: a non-negative integer SQLite can bind (a larger one raises ``OverflowError`` there: a 500).
- ``Metres``: a world coordinate within a kilometre of the origin (the arena is 3 m wide).
- ``Text`` / ``Phrase``: text normalised to NFC with ``\\r\\n`` as ``\\n``; a lone surrogate (cannot be stored as
  UTF-8) or a control character other than newline (ESC, NUL, bidi overrides that make a log line lie) is refused
  with its position, never stored or echoed.

``clean_text`` is the same rule for text that must be kept rather than refused (a drone's event text): every
refused character becomes U+FFFD. ``describe_errors`` renders a pydantic ``ValidationError`` as field + reason,
never the rejected value, so an error body always renders and never echoes a secret or a file.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable, Mapping
from typing import Annotated, Any

from pydantic import AfterValidator, ConfigDict, Field, ValidationError

SEED_MAX = 2**31 - 1
SCENARIO_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"  # a name, never a path: no '/', no '.'
DRONE_ID_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"  # drone_link.wire.keys: the id is a zenoh key chunk
SQLITE_INT_MAX = 2**63 - 1
METRES_MAX = 1000.0

FINITE = ConfigDict(extra="forbid", allow_inf_nan=False)

# Unicode format characters that reorder or hide text (Trojan Source); other format characters (e.g. the zero-width
# joiner inside emoji) are harmless and stay.
_BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def _refused(ch: str) -> bool:
    if ch == "\n":
        return False
    category = unicodedata.category(ch)
    return category in ("Cc", "Cs") or ch in _BIDI_CONTROLS or ch in "\u2028\u2029"


def _normalise(text: str) -> str:
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    try:
        return unicodedata.normalize("NFC", text)
    except UnicodeError:  # pragma: no cover - normalize accepts lone surrogates; kept for safety
        return text


def check_text(text: str) -> str:
    """``text`` normalised, or ValueError naming the first refused character (by code point, not echoed)."""
    text = _normalise(text)
    for i, ch in enumerate(text):
        if _refused(ch):
            kind = "a lone surrogate (not valid UTF-8)" if unicodedata.category(ch) == "Cs" else "a control character"
            raise ValueError(f"character {i} is {kind} U+{ord(ch):04X}; send plain text (newlines are fine)")
    return text


def clean_text(text: str) -> str:
    """``text`` normalised with every refused character replaced by U+FFFD (for text that must be kept)."""
    return "".join("\ufffd" if _refused(ch) else ch for ch in _normalise(text))


Text = Annotated[str, AfterValidator(check_text)]
Phrase = Annotated[str, AfterValidator(check_text), Field(min_length=1, max_length=200)]
Identifier = Annotated[str, AfterValidator(check_text), Field(min_length=1, max_length=64)]
ScenarioName = Annotated[str, Field(pattern=SCENARIO_NAME_PATTERN)]
DroneId = Annotated[str, Field(pattern=DRONE_ID_PATTERN)]
Seed = Annotated[int, Field(ge=0, le=SEED_MAX)]
SqlInt = Annotated[int, Field(ge=0, le=SQLITE_INT_MAX)]
Metres = Annotated[float, Field(ge=-METRES_MAX, le=METRES_MAX, allow_inf_nan=False)]


def describe_errors(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Pydantic / FastAPI error dicts as JSON-safe {loc, msg, type}: no input (it may be NaN, a surrogate, a
    secret or a file's content) and no ctx (it may hold an exception object)."""
    return [{"loc": [p if isinstance(p, (int, str)) else str(p) for p in err.get("loc", ())],
             "msg": clean_text(str(err.get("msg", ""))), "type": str(err.get("type", ""))} for err in errors]


def error_summary(exc: ValidationError) -> str:
    """One line, ``field: reason; field: reason`` (tool results, scenario-file errors)."""
    errors = describe_errors(exc.errors(include_url=False, include_input=False, include_context=False))
    return "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(input)'}: {e['msg']}" for e in errors)
