"""GNSS time: NMEA date + time of day -> absolute UTC ns, and the clock model for epochs.

NMEA sentences carry the UTC time of day; only RMC (``ddmmyy``) and ZDA carry a date. An
epoch's absolute time uses its own date when it has one, else the date carried over from
earlier epochs (advanced at midnight), else the host's date (the day that puts the epoch
nearest to the host clock). Two receiver quirks are repaired:

* **midnight**: a time of day that wraps (23:59:59.9 -> 00:00:00.0) moves to the next day,
  also when the receiver's RMC date changes one epoch late;
* **GPS week rollover**: a receiver with old firmware reports dates exactly 1024 weeks
  (19.6 years) early after a rollover. With ``week_rollover`` on, a date that lies within
  ``ROLLOVER_TOLERANCE_NS`` of k x 1024 weeks before the host clock is moved forward by k x 1024 weeks.
"""

from __future__ import annotations

import datetime as dt

from sovkit.clock import ClockModel

SECOND = 1_000_000_000
DAY_NS = 86_400 * SECOND
HALF_DAY_NS = DAY_NS // 2
ROLLOVER_NS = 1024 * 7 * DAY_NS
ROLLOVER_TOLERANCE_NS = 3 * DAY_NS
_EPOCH = dt.date(1970, 1, 1)


def time_of_day_ns(t: dt.time) -> int:
    """ns since midnight of a ``datetime.time`` (microsecond resolution, as NMEA has)."""
    return ((t.hour * 60 + t.minute) * 60 + t.second) * SECOND + t.microsecond * 1000


def day_number(d: dt.date) -> int:
    """Days since 1970-01-01."""
    return (d - _EPOCH).days


def rollover_weeks(utc_ns: int, host_ns: int) -> int:
    """Multiples of 1024 weeks by which ``utc_ns`` lags ``host_ns`` (0 if it does not)."""
    k = round((host_ns - utc_ns) / ROLLOVER_NS)
    if k >= 1 and abs(host_ns - (utc_ns + k * ROLLOVER_NS)) <= ROLLOVER_TOLERANCE_NS:
        return k
    return 0


class UtcResolver:
    """Turn (time of day, optional date) per epoch into absolute UTC ns, in epoch order."""

    def __init__(self, *, week_rollover: bool = True) -> None:
        self.week_rollover = week_rollover
        self._last_utc: int | None = None
        self.midnight_rollovers = 0
        self.week_rollovers_fixed = 0  # epochs whose date was moved by 1024 weeks
        self.backwards = 0  # epochs older than the previous one

    def resolve(self, tod_ns: int, date: dt.date | None, date_source: str, host_ns: int) -> tuple[int, str]:
        """Absolute UTC ns of an epoch and where its date came from."""
        last = self._last_utc
        if date is not None:
            utc = day_number(date) * DAY_NS + tod_ns
            if self.week_rollover:
                k = rollover_weeks(utc, host_ns)
                if k:
                    utc += k * ROLLOVER_NS
                    self.week_rollovers_fixed += 1
            source = date_source
            if last is not None and last - HALF_DAY_NS > utc > last - DAY_NS - HALF_DAY_NS:
                utc += DAY_NS  # the date did not advance at midnight yet (a known RMC lag)
                source = "carried"
        elif last is not None:
            utc = (last // DAY_NS) * DAY_NS + tod_ns
            if utc < last - HALF_DAY_NS:
                utc += DAY_NS
            source = "carried"
        else:
            utc = round((host_ns - tod_ns) / DAY_NS) * DAY_NS + tod_ns
            source = "host"
        if last is not None:
            if utc // DAY_NS > last // DAY_NS and utc - last < HALF_DAY_NS:
                self.midnight_rollovers += 1
            if utc < last:
                self.backwards += 1
        self._last_utc = utc
        return utc, source


def gnss_clock() -> ClockModel:
    """Clock model for GNSS epochs: UTC ns in, never wraps; buckets suit 1 .. 20 Hz.

    One-second buckets hold 1 to 20 epochs; a 30 s window follows host clock drift. An
    epoch that arrives 2 s late, or a UTC time that jumps (replayed log, receiver reset)
    starts a new segment.
    """
    return ClockModel(
        tick_ns=1,
        wrap_ticks=None,
        bucket_ns=SECOND,
        window_ns=30 * SECOND,
        max_latency_ns=2 * SECOND,
        max_lead_ns=50_000_000,
    )
