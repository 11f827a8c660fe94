"""ACFR (Sirius/IMOS) stereo image names, listing and left/right pairing by time.

Names look like `PR_20240512_031500_123_LC16.tif` (left, colour Bayer RGGB) and `..._RC16.tif` (right, grey): the
UTC date, time and milliseconds of the exposure, the side (LC/RC) and the bit depth. Stamps are therefore quantised
to 1 ms; `acfr_image_name` rounds to the nearest millisecond.
"""

from __future__ import annotations

import datetime as _dt
import logging
import re
from collections.abc import Iterable
from typing import Literal

import numpy as np

from core.measurements import ImagePairs

logger = logging.getLogger(__name__)

_NAME_RE = re.compile(
    r"^(?P<prefix>[A-Za-z]+)_(?P<date>\d{8})_(?P<time>\d{6})_(?P<ms>\d{3})_(?P<side>[LR])C(?P<bits>\d+)\.(?P<ext>\w+)$")

Side = Literal["L", "R"]


def acfr_image_name(stamp_s: float, side: Side, *, prefix: str = "PR", bits: int = 16, ext: str = "tif") -> str:
    """`PR_YYYYMMDD_HHMMSS_mmm_LC16.tif` for a UTC epoch stamp (rounded to the millisecond)."""
    if side not in ("L", "R"):
        raise ValueError(f"side must be 'L' or 'R', got {side!r}")
    ms_total = int(round(float(stamp_s) * 1000.0))
    sec, ms = divmod(ms_total, 1000)
    t = _dt.datetime.fromtimestamp(sec, tz=_dt.timezone.utc)
    return f"{prefix}_{t:%Y%m%d_%H%M%S}_{ms:03d}_{side}C{bits}.{ext}"


def parse_acfr_image_name(name: str) -> tuple[float, Side]:
    """(stamp_s UTC epoch, "L" | "R") of an ACFR image name; ValueError naming the expected layout if it is not one.

    A leading folder is ignored (`i20240512_031500_cv/PR_..._LC16.tif` works).
    """
    base = str(name).replace("\\", "/").rsplit("/", 1)[-1]
    m = _NAME_RE.match(base)
    if not m:
        raise ValueError(f"{name!r} is not an ACFR image name (expected PR_YYYYMMDD_HHMMSS_mmm_LC16.tif or RC16)")
    try:
        t = _dt.datetime.strptime(m["date"] + m["time"], "%Y%m%d%H%M%S").replace(tzinfo=_dt.timezone.utc)
    except ValueError:
        raise ValueError(f"{name!r}: {m['date']}_{m['time']} is not a valid date and time") from None
    return t.timestamp() + int(m["ms"]) / 1000.0, m["side"]  # type: ignore[return-value]


def is_acfr_image_name(name: str) -> bool:
    try:
        parse_acfr_image_name(name)
    except ValueError:
        return False
    return True


_SIDE_RES = (
    (re.compile(r"(?:^|[_\-.])(L|R)C\d*\.\w+$"), None),  # ..._LC16.tif
    (re.compile(r"(?:^|[_\-.])(L|R)\.\w+$", re.I), None),  # ..._L.png
    (re.compile(r"(left|right)", re.I), {"left": "L", "right": "R"}),
)


def image_side(name: str) -> Side:
    """"L" or "R" of an image name: ACFR `_LC16`/`_RC16`, else a `_L.`/`_R.` suffix, else 'left'/'right' in it."""
    base = str(name).replace("\\", "/").rsplit("/", 1)[-1]
    for rx, mapping in _SIDE_RES:
        m = rx.search(base)
        if m:
            g = m.group(1)
            return (mapping[g.lower()] if mapping else g.upper())  # type: ignore[return-value]
    raise ValueError(f"{name!r}: cannot tell the left from the right camera (expected _LC16/_RC16, _L/_R or "
                     "left/right in the name)")


def pair_images(names: Iterable[str], max_dt_s: float = 0.01,
                stamps_s: dict[str, float] | None = None) -> tuple[ImagePairs, list[str]]:
    """Pair left and right images by time: each left takes the nearest right within `max_dt_s`, one-to-one.

    Args:
        names: image names: ACFR names, or any names with a side marker when `stamps_s` gives their times.
        max_dt_s: largest left/right time difference of a pair.
        stamps_s: optional name -> stamp (s) overriding the time parsed from the name (e.g. VIS image times).

    Returns:
        (pairs sorted by the left image's time, unpaired names sorted by time).
    Raises:
        ValueError naming an image whose time or side cannot be found.
    """
    lefts: list[tuple[float, str]] = []
    rights: list[tuple[float, str]] = []
    for n in names:
        if stamps_s is not None and n in stamps_s:
            t, side = float(stamps_s[n]), image_side(n)
        else:
            t, side = parse_acfr_image_name(n)
        (lefts if side == "L" else rights).append((t, n))
    lefts.sort()
    rights.sort()
    rt = np.array([t for t, _ in rights]) if rights else np.zeros(0)
    used = np.zeros(len(rights), bool)
    out_t, out_l, out_r, unpaired = [], [], [], []
    for t, n in lefts:
        best = -1
        if len(rt):
            k = int(np.searchsorted(rt, t))
            cands = [j for j in (k - 1, k, k + 1) if 0 <= j < len(rt) and not used[j]]
            # A right image already taken by an earlier left cannot pair again; look a little further out.
            j = k - 2
            while j >= 0 and used[j] and t - rt[j] <= max_dt_s:
                j -= 1
            if j >= 0 and not used[j]:
                cands.append(j)
            j = k + 2
            while j < len(rt) and used[j] and rt[j] - t <= max_dt_s:
                j += 1
            if j < len(rt) and not used[j]:
                cands.append(j)
            cands = [j for j in cands if abs(rt[j] - t) <= max_dt_s + 1e-9]
            if cands:
                best = min(cands, key=lambda j: abs(rt[j] - t))
        if best < 0:
            unpaired.append((t, n))
            continue
        used[best] = True
        out_t.append(t)
        out_l.append(n)
        out_r.append(rights[best][1])
    unpaired += [rights[j] for j in range(len(rights)) if not used[j]]
    unpaired.sort()
    return ImagePairs(np.asarray(out_t, dtype=float), out_l, out_r), [n for _, n in unpaired]
