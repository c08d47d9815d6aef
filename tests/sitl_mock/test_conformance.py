"""The mock against traces recorded from the real autopilots (tests/data/traces).

Each exchange of `tests.support.conformance_run.EXCHANGES` (boot, streams,
parameters, missions in both forms, fence and rally, the current item, modes,
a flight, each fault, a crash) runs against `uav-replan mock` (a child
process per exchange, started when the exchange starts and booting when it
first speaks, `--wait-for-client`, as the recorder starts a fresh SITL;
loopback only; side by side; PX4 at speed-up 5, ArduPilot at 10, the traces'
times scaled by their own speed-up) and is compared with the trace recorded
from the real binary, one test per exchange and facet
(`tests.support.conformance.FACETS`: kinds of messages present, their rates,
field values and bits, the mission protocol, ACK results, STATUSTEXT texts,
timing).

The comparisons are the strict ones. Where the mock differs from the real
autopilot on purpose the test is marked `xfail(strict=True)` with the reason
(`KNOWN`): a change of the mock that closes the difference turns it into
XPASS, which strict makes a failure, so whoever closes it removes the entry.
Timing is compared in simulated seconds with a tolerance of about a second
plus 0.15 s per unit of speed-up and a quarter of the time; an exchange whose
timing differs runs once more, alone, and fails only if it differs again (in
the default run, beside the rest of the suite, ArduPilot's motor-fault
exchange once armed 6 s late). A machine so busy that even a lone exchange
lags by more than that makes the timing facets fail (rerun on a quieter
machine). Refresh the traces with
`python benchmarks/conformance.py record ...` (tests/data/traces/README.md);
`python benchmarks/conformance.py compare --against mock --traces
tests/data/traces` prints every difference.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from tests.support import conformance as C
from tests.support import conformance_run as R

pytestmark = [pytest.mark.network, pytest.mark.timeout(240)]

TRACES = Path(__file__).resolve().parents[1] / "data" / "traces"
MOCK_SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}
AUTOPILOTS = ("ardupilot", "px4")

# (autopilot, exchange, facet) -> how the mock differs today (from `compare`), each a
# difference kept on purpose (docs/mock.md says why).
LIGHT = ("PX4 streams at the mock's light default (Px4Params.rates, docs/mock.md "
         "\"Streams\"), a tenth of PX4 SIH's rates; PX4 SIH's own are behind "
         "--px4-rates real (test_px4_real_rates_are_px4_sihs)")
KNOWN: dict[tuple[str, str, str], str] = {
    ("px4", name, "rates"): LIGHT
    for name in ("boot", "streams", "params", "mission_current", "modes", "flight",
                 "fault_battery", "fault_motor", "fault_gps", "crash")
}


def _recorded(autopilot: str) -> dict[str, C.Trace]:
    return {p.stem: C.load(p) for p in sorted((TRACES / autopilot).glob("*.jsonl"))}


_RUNS: dict[str, dict[str, C.Trace]] = {}


def mock_traces(autopilot: str) -> dict[str, C.Trace]:
    """Every recorded exchange run once against the mock (cached for the module)."""
    if autopilot not in _RUNS:
        names = [n for n in R.EXCHANGES if n in _recorded(autopilot)]
        got = R.run_mock(autopilot, names, MOCK_SPEEDUP[autopilot])
        _RUNS[autopilot] = {n: C.parse(recs) for n, recs in got.items()}
    return _RUNS[autopilot]


def _cases() -> list[Any]:
    out = []
    for ap in AUTOPILOTS:
        for name in _recorded(ap):
            for facet in C.FACETS:
                reason = KNOWN.get((ap, name, facet))
                marks = [pytest.mark.xfail(strict=True, reason=f"mock differs: {reason}")] \
                    if reason else []
                out.append(pytest.param(ap, name, facet, marks=marks,
                                        id=f"{ap}-{name}-{facet}"))
    return out


def test_traces_are_there() -> None:
    """Every exchange has a recorded trace for both autopilots, small, with its
    provenance in the header."""
    for ap in AUTOPILOTS:
        rec = _recorded(ap)
        assert set(rec) == set(R.EXCHANGES), (ap, sorted(set(R.EXCHANGES) - set(rec)))
        for name, tr in rec.items():
            path = TRACES / ap / f"{name}.jsonl"
            assert path.stat().st_size < 100_000, path
            h = tr.header
            assert h["autopilot"] == ap and h["exchange"] == name
            assert h["binary"] and h["version"] and h["speedup"] and h["date"] and h["command"]
            assert not tr.errors, (ap, name, tr.errors)
            # the recorder kept up with the vehicle (its clock on a straight line)
            assert h.get("clock_spread_s", 0.0) <= 0.5, (ap, name, h.get("clock_spread_s"))


@pytest.mark.parametrize(("autopilot", "exchange", "facet"), _cases())
def test_mock_conforms(autopilot: str, exchange: str, facet: str) -> None:
    ref = _recorded(autopilot)[exchange]
    cand = mock_traces(autopilot)[exchange]
    diffs = C.compare(ref, cand)[facet]
    if diffs and facet == "timing":
        # The exchanges run side by side; a busy machine (the rest of the
        # suite beside them) can hold one back past the tolerance: that
        # exchange runs once more alone, and a real difference shows again.
        again = R.run_mock(autopilot, [exchange], MOCK_SPEEDUP[autopilot])
        diffs = C.compare(ref, C.parse(again[exchange]))[facet]
    assert not diffs, "\n".join(diffs)


def test_px4_real_rates_are_px4_sihs() -> None:
    """`--px4-rates real` streams as PX4 SIH does: the boot exchange's kinds and rates
    (ATTITUDE 100 Hz, GLOBAL_POSITION_INT 50 Hz, ... on the API link), against the
    trace, one vehicle in real time as the trace was recorded."""
    ref = _recorded("px4")["boot"]
    got = R.run_mock("px4", ["boot"], 1.0, extra=["--px4-rates", "real"])
    diffs = C.compare(ref, C.parse(got["boot"]))
    assert not diffs["rates"] and not diffs["kinds"], diffs


def test_the_comparison_finds_nothing_between_a_trace_and_itself() -> None:
    for ap in AUTOPILOTS:
        for name, tr in _recorded(ap).items():
            assert not any(C.compare(tr, tr).values()), (ap, name)


def test_no_mock_left_running() -> None:
    """The module's mock processes are gone once their exchanges ran."""
    for ap in AUTOPILOTS:
        mock_traces(ap)
    me = os.getpid()
    for d in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        assert not (ppid == me and "gcs_bridge.cli mock" in cmd), cmd
