"""Device URLs: ``scheme://netloc/path?name=value&...``, parsed once, options typed and checked.

Grammar (RFC 3986 subset; docs/drivers.md gives each scheme's options)::

    url       = scheme "://" [ netloc ] [ path ] [ "?" options ]
    scheme    = letter *( letter / digit / "+" / "-" / "." )      ; lower-cased
    netloc    = host or "VID:PID" (4 hex digits each) or a device name (emu://scanner)
    path      = "/" ... ; percent-decoded; serial:///dev/ttyUSB0, folder:///srv/export
    options   = option *( "&" option )
    option    = name "=" value                                   ; percent-decoded

Each option name may appear once; a backend declares its options with :class:`Option` and
:meth:`DeviceURL.options` raises :class:`DeviceURLError` for an unknown name (listing the known
ones), a repeated one, or a value of the wrong type. Fragments (``#...``) are refused.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping
from urllib.parse import quote, unquote

from drivers.errors import DeviceURLError

_SCHEME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*$")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
_VIDPID_RE = re.compile(r"^([0-9A-Fa-f]{4}):([0-9A-Fa-f]{4})$")

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


@dataclass(frozen=True)
class Option:
    """One URL option a backend accepts.

    ``type`` is ``int``, ``float``, ``str`` or ``bool`` (``1/0/true/false/yes/no/on/off``);
    ``choices`` restricts the value; ``minimum``/``maximum`` bound numbers (inclusive);
    ``parse`` replaces the conversion (it raises ``ValueError`` on a bad value).
    """

    name: str
    type: type = str
    default: Any = None
    choices: tuple | None = None
    minimum: float | None = None
    maximum: float | None = None
    help: str = ""
    parse: Callable[[str], Any] | None = None

    def convert(self, raw: str, url: str) -> Any:
        where = f"{url}: option {self.name}={raw!r}"
        try:
            if self.parse is not None:
                value = self.parse(raw)
            elif self.type is bool:
                low = raw.lower()
                if low not in _TRUE | _FALSE:
                    raise ValueError("expected one of 1/0, true/false, yes/no, on/off")
                value = low in _TRUE
            elif self.type is int:
                value = int(raw, 0) if raw.lower().startswith(("0x", "0o", "0b")) else int(raw)
            elif self.type is float:
                value = float(raw)
                if not math.isfinite(value):
                    raise ValueError("expected a finite number")
            else:
                value = raw
        except ValueError as exc:
            raise DeviceURLError(f"{where}: {exc}") from None
        if self.choices is not None and value not in self.choices:
            raise DeviceURLError(f"{where}: must be one of "
                                 f"{', '.join(str(c) for c in self.choices)}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.minimum is not None and value < self.minimum:
                raise DeviceURLError(f"{where}: must be at least {self.minimum:g}")
            if self.maximum is not None and value > self.maximum:
                raise DeviceURLError(f"{where}: must be at most {self.maximum:g}")
        return value


@dataclass(frozen=True)
class DeviceURL:
    """A parsed device URL. ``raw`` is the text given; ``query`` the raw option strings."""

    raw: str
    scheme: str
    netloc: str
    path: str
    query: Mapping[str, str] = field(default_factory=dict)

    @property
    def location(self) -> str:
        """netloc and path joined: the file-system path of ``folder://`` and ``replay://``.

        ``replay:///abs/dir`` gives ``/abs/dir``; ``replay://rel/dir`` gives ``rel/dir``.
        """
        return self.netloc + self.path

    def options(self, spec: Iterable[Option]) -> dict[str, Any]:
        """The typed options, defaults filled in; unknown names raise :class:`DeviceURLError`."""
        spec = list(spec)
        known = {o.name: o for o in spec}
        unknown = sorted(set(self.query) - set(known))
        if unknown:
            allowed = ", ".join(sorted(known)) or "none"
            raise DeviceURLError(f"{self.raw}: unknown option(s) {', '.join(unknown)} for "
                                 f"{self.scheme}:// (known options: {allowed})")
        return {name: (opt.convert(self.query[name], self.raw) if name in self.query
                       else opt.default) for name, opt in known.items()}

    def vid_pid(self) -> tuple[int, int]:
        """The netloc as ``(vendor id, product id)`` for ``usb://VID:PID`` and ``hid://VID:PID``."""
        return parse_vid_pid(self.netloc, self.raw)

    def with_options(self, **values: Any) -> "DeviceURL":
        """A copy with options added or replaced (``None`` removes one)."""
        query = dict(self.query)
        for k, v in values.items():
            if v is None:
                query.pop(k, None)
            else:
                query[k] = str(v).lower() if isinstance(v, bool) else str(v)
        return parse_url(format_url(self.scheme, self.netloc, self.path, query))

    def __str__(self) -> str:
        return self.raw


def parse_vid_pid(text: str, url: str = "") -> tuple[int, int]:
    m = _VIDPID_RE.match(text)
    if not m:
        raise DeviceURLError(f"{url or text}: expected VID:PID as two 4-digit hex numbers "
                             f"(e.g. usb://1d6b:0104), got {text!r}")
    return int(m.group(1), 16), int(m.group(2), 16)


def parse_url(url: str | DeviceURL) -> DeviceURL:
    """Parse a device URL (see the module docstring); raises :class:`DeviceURLError`."""
    if isinstance(url, DeviceURL):
        return url
    if not isinstance(url, str):
        raise DeviceURLError(f"a device URL must be a string, got {type(url).__name__}")
    text = url.strip()
    if "://" not in text:
        raise DeviceURLError(f"{url!r}: not a device URL; expected scheme://..., e.g. "
                             "serial:///dev/ttyUSB0 or emu://scanner")
    scheme, rest = text.split("://", 1)
    if not _SCHEME_RE.match(scheme):
        raise DeviceURLError(f"{url!r}: bad scheme {scheme!r}")
    if "#" in rest:
        raise DeviceURLError(f"{url!r}: fragments (#...) are not allowed in device URLs")
    rest, _, qs = rest.partition("?")
    netloc, slash, path = rest.partition("/")
    path = slash + path
    query: dict[str, str] = {}
    if qs:
        for part in qs.split("&"):
            if not part:
                continue
            name, eq, value = part.partition("=")
            name = unquote(name)
            if not eq:
                raise DeviceURLError(f"{url!r}: option {name!r} needs a value (name=value)")
            if not _NAME_RE.match(name):
                raise DeviceURLError(f"{url!r}: bad option name {name!r}")
            if name in query:
                raise DeviceURLError(f"{url!r}: option {name!r} given twice")
            query[name] = unquote(value)
    return DeviceURL(raw=text, scheme=scheme.lower(), netloc=unquote(netloc),
                     path=unquote(path), query=query)


def format_url(scheme: str, netloc: str = "", path: str = "",
               options: Mapping[str, Any] | None = None) -> str:
    """Build a URL string from its parts (values percent-encoded where needed)."""
    text = f"{scheme}://{quote(netloc, safe=':@.-_~')}{quote(path, safe='/:@.-_~')}"
    if options:
        text += "?" + "&".join(f"{quote(str(k))}={quote(str(v), safe=':,@.-_~/')}"
                               for k, v in options.items())
    return text
