"""NMEA-0183 to ``GpsFix``: line framing here, sentence parsing by pynmea2.

The decoder takes bytes as they come off a serial port or a file: it frames lines, counts
and skips what is not a sentence (garbage bytes, over-long lines, checksum errors, sentences
pynmea2 cannot parse), and turns GGA and RMC sentences with a valid position into
:class:`NmeaFix` records. VTG (and RMC) supply speed and course; GGA supplies fix quality,
HDOP, satellites and altitude, which later RMC fixes carry over. GGA has no date, so its UTC
time uses the last date seen (RMC or ZDA) and is NaN before one; a GGA just past midnight
rolls the date on. No-fix sentences (GGA quality 0 or no satellites, RMC status V) are counted,
not returned: a position the receiver itself marks invalid is not a measurement.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from pathlib import Path

import pynmea2

from optctl.core.errors import FormatError
from optctl.core.messages import FixStatus, GpsFix

MAX_LINE_BYTES = 256  # NMEA allows 82; proprietary sentences run longer
KNOTS_TO_MPS = 1852.0 / 3600.0
FALLBACK_HDOP = 2.0  # before any GGA says otherwise (or when it says nonsense)
MAX_HDOP = 100.0  # the field is at most 99.9
_DAY_S = 86400.0

# GGA quality -> status; 0 (invalid), 6 (dead reckoning), 7 (manual), 8 (simulated) are no fix
_GGA_STATUS = {1: FixStatus.FIX, 2: FixStatus.SBAS_FIX, 3: FixStatus.FIX,
               4: FixStatus.GBAS_FIX, 5: FixStatus.GBAS_FIX}
# RMC mode indicator (NMEA 2.3) -> status; N (not valid) and E (estimated) are no fix
_RMC_STATUS = {"A": FixStatus.FIX, "D": FixStatus.SBAS_FIX, "R": FixStatus.GBAS_FIX,
               "F": FixStatus.GBAS_FIX, "P": FixStatus.FIX, "": FixStatus.FIX}


@dataclass(frozen=True, slots=True)
class NmeaFix:
    """One decoded position: what a sentence said, with the quality figures known then."""

    sentence: str           # "GGA" or "RMC"
    utc_time_s: float       # Unix seconds; NaN when no date is known yet
    time_of_day_s: float    # UTC seconds since midnight, as the sentence gives it
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    status: FixStatus
    hdop: float
    satellites: int
    ground_speed_mps: float
    track_deg: float        # clockwise from true north

    def message(self, stamp: float, uere_m: float) -> GpsFix:
        hdop = self.hdop if 0 < self.hdop <= MAX_HDOP else FALLBACK_HDOP  # NaN fails too
        return GpsFix(stamp=stamp, latitude_deg=self.latitude_deg,
                      longitude_deg=self.longitude_deg, altitude_m=self.altitude_m,
                      status=self.status, hdop=self.hdop, satellites=self.satellites,
                      position_variance_m2=(hdop * uere_m) ** 2, utc_time_s=self.utc_time_s,
                      ground_speed_mps=self.ground_speed_mps,
                      track_rad=math.radians(self.track_deg))


@dataclass
class NmeaCounters:
    """What the decoder saw; everything but ``fixes`` was skipped."""

    sentences: int = 0
    fixes: int = 0
    no_fix: int = 0
    checksum_errors: int = 0
    missing_checksum: int = 0
    parse_errors: int = 0
    unsupported: int = 0
    garbage_bytes: int = 0
    overlong_lines: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


def _seconds_of_day(t: dt.time | None) -> float | None:
    if t is None:
        return None
    return t.hour * 3600 + t.minute * 60 + t.second + t.microsecond * 1e-6


def _float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class NmeaDecoder:
    """Bytes in, :class:`NmeaFix` out; keeps the partial line and the last quality figures."""

    def __init__(self, require_checksum: bool = True):
        self.require_checksum = require_checksum
        self.counters = NmeaCounters()
        self._pending = bytearray()
        self._date: dt.date | None = None
        self._last_time_of_day: float | None = None
        self._hdop = math.nan
        self._satellites = 0
        self._altitude_m = math.nan
        self._speed_mps = math.nan
        self._track_deg = math.nan
        self._void_epoch: float | None = None  # time of day of the last no-fix GGA

    def feed(self, data: bytes) -> list[NmeaFix]:
        """Decode every complete line in ``pending + data``; keep the unfinished rest."""
        self._pending += data
        fixes = []
        while True:
            end = self._pending.find(b"\n")
            if end < 0:
                if len(self._pending) > MAX_LINE_BYTES:  # no line end in sight: noise
                    self.counters.garbage_bytes += len(self._pending)
                    self.counters.overlong_lines += 1
                    self._pending.clear()
                return fixes
            raw = bytes(self._pending[:end])
            del self._pending[:end + 1]
            fix = self.decode_line(raw)
            if fix is not None:
                fixes.append(fix)

    def flush(self) -> list[NmeaFix]:
        """Decode a last line without its line end (a log cut short)."""
        raw, self._pending = bytes(self._pending), bytearray()
        fix = self.decode_line(raw) if raw.strip() else None
        return [fix] if fix is not None else []

    def decode_line(self, raw: bytes) -> NmeaFix | None:
        counters = self.counters
        raw = raw.rstrip(b"\r\t ")
        if len(raw) > MAX_LINE_BYTES:
            counters.garbage_bytes += len(raw)
            counters.overlong_lines += 1
            return None
        start = max(raw.rfind(b"$"), raw.rfind(b"!"))
        if start < 0:
            counters.garbage_bytes += len(raw)
            return None
        counters.garbage_bytes += start
        try:
            line = raw[start:].decode("ascii")
        except UnicodeDecodeError:
            counters.garbage_bytes += len(raw) - start
            return None
        has_checksum = len(line) >= 3 and line[-3] == "*"
        if not has_checksum and self.require_checksum:
            counters.missing_checksum += 1
            return None
        try:
            sentence = pynmea2.parse(line, check=self.require_checksum)
        except pynmea2.ChecksumError:
            counters.checksum_errors += 1
            return None
        except pynmea2.SentenceTypeError:
            counters.unsupported += 1
            return None
        except (pynmea2.ParseError, ValueError):
            counters.parse_errors += 1
            return None
        counters.sentences += 1
        kind = getattr(sentence, "sentence_type", "")
        try:
            if kind == "GGA":
                return self._gga(sentence)
            if kind == "RMC":
                return self._rmc(sentence)
            if kind == "VTG":
                self._vtg(sentence)
            elif kind == "ZDA":
                self._zda(sentence)
            else:
                counters.unsupported += 1
        except (ValueError, TypeError, AttributeError, OverflowError):
            counters.parse_errors += 1  # a field pynmea2 cannot convert, a year past 9999
        return None

    # -- sentences -----------------------------------------------------------------------
    def _position(self, sentence) -> tuple[float, float] | None:
        if not sentence.lat or not sentence.lon or sentence.lat_dir not in ("N", "S") \
                or sentence.lon_dir not in ("E", "W"):
            return None
        lat, lon = sentence.latitude, sentence.longitude
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90
                and abs(lon) <= 180):
            return None
        return lat, lon

    def _utc(self, time_of_day: float | None) -> float:
        if time_of_day is None or self._date is None:
            return math.nan
        date = self._date
        if self._last_time_of_day is not None and \
                time_of_day < self._last_time_of_day - _DAY_S / 2:
            date = self._date = date + dt.timedelta(days=1)  # GGA just after midnight
        self._last_time_of_day = time_of_day
        midnight = dt.datetime(date.year, date.month, date.day, tzinfo=dt.UTC).timestamp()
        return midnight + time_of_day

    def _fix(self, kind: str, sentence, status: FixStatus | None) -> NmeaFix | None:
        position = self._position(sentence)
        if status is None or position is None:
            self.counters.no_fix += 1
            return None
        time_of_day = _seconds_of_day(sentence.timestamp)
        fix = NmeaFix(kind, self._utc(time_of_day),
                      math.nan if time_of_day is None else time_of_day, position[0],
                      position[1], self._altitude_m, status, self._hdop, self._satellites,
                      self._speed_mps, self._track_deg)
        self.counters.fixes += 1  # only once the fix is built: a bad field raises above
        return fix

    def _gga(self, sentence) -> NmeaFix | None:
        quality = int(sentence.gps_qual or 0)
        satellites = int(sentence.num_sats or 0)
        status = _GGA_STATUS.get(quality) if satellites > 0 else None  # as gpsd: no sats, no fix
        if status is not None:
            self._hdop = _float(sentence.horizontal_dil)
            self._satellites = satellites
            self._altitude_m = _float(sentence.altitude)
            self._void_epoch = None
        else:
            self._void_epoch = _seconds_of_day(sentence.timestamp)
        return self._fix("GGA", sentence, status)

    def _rmc(self, sentence) -> NmeaFix | None:
        date, time_of_day = sentence.datestamp, _seconds_of_day(sentence.timestamp)
        if isinstance(date, dt.date):  # pynmea2 hands back the raw text it cannot parse
            self._date, self._last_time_of_day = date, time_of_day
        status = None
        void = self._void_epoch is not None and \
            self._void_epoch == _seconds_of_day(sentence.timestamp)
        if sentence.status == "A" and not void:  # as gpsd: GGA said void
            status = _RMC_STATUS.get(getattr(sentence, "mode_indicator", "") or "")
            self._speed_mps = _float(sentence.spd_over_grnd) * KNOTS_TO_MPS
            self._track_deg = _float(sentence.true_course)
        return self._fix("RMC", sentence, status)

    def _vtg(self, sentence) -> None:
        if getattr(sentence, "faa_mode", "") == "N":
            return
        knots = _float(sentence.spd_over_grnd_kts)
        self._speed_mps = knots * KNOTS_TO_MPS if math.isfinite(knots) else \
            _float(sentence.spd_over_grnd_kmph) / 3.6
        self._track_deg = _float(sentence.true_track)

    def _zda(self, sentence) -> None:
        if sentence.year and sentence.month and sentence.day:
            date = dt.date(int(sentence.year), int(sentence.month), int(sentence.day))
            self._date, self._last_time_of_day = date, _seconds_of_day(sentence.timestamp)


class EpochFilter:
    """Passes the first fix of each receiver epoch: GGA and RMC of one second are one
    measurement, and a pose estimator must not count it twice."""

    def __init__(self):
        self._last: float | None = None
        self.duplicates = 0

    def accept(self, fix: NmeaFix) -> bool:
        key = fix.time_of_day_s
        if self._last is not None and key == self._last:
            self.duplicates += 1
            return False
        self._last = key
        return True


def read_nmea(path: str | Path, require_checksum: bool = True) -> tuple[list[NmeaFix],
                                                                          NmeaCounters]:
    """Every fix of an NMEA text log, and what was skipped (a truncated last line, say)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise FormatError("file not found", str(path)) from None
    except OSError as problem:
        raise FormatError(f"cannot read: {problem.strerror}", str(path)) from None
    decoder = NmeaDecoder(require_checksum)
    fixes = decoder.feed(data) + decoder.flush()
    if decoder.counters.sentences == 0:
        raise FormatError("no NMEA-0183 sentences found", str(path))
    return fixes, decoder.counters
