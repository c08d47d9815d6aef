"""Mutation testing of the cores with mutmut 3, one module at a time, in a copy.

    .venv/bin/pip install '.[mutation]'
    nice -n 19 .venv/bin/python benchmarks/mutation.py            # every module
    nice -n 19 .venv/bin/python benchmarks/mutation.py division   # one module

Each module runs in its own copy of the work tree under a temporary folder
(`--workdir`), so the shared tree is never mutated and mutmut's `mutants/`
folder never appears in it. The copy gets a `[tool.mutmut]` section naming
the one file to mutate and the default-suite (not slow) test files relevant
to it; mutmut runs, per mutant, only the tests that call the mutated function,
with one worker. The run is a report, not part of `.ci/run`: about 25 minutes
on two cores for every module.

A surviving mutant is matched against `EQUIVALENT` below (by function and by
the exact line before and after the mutation, so the list survives edits
elsewhere in the file); a match is counted as equivalent, with the reason
given there. The table this prints is the one in docs/testing.md; the
per-mutant results and the diffs of the survivors go to `--out`.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTMUT = Path(sys.executable).parent / "mutmut"


@dataclass(frozen=True)
class Target:
    name: str
    source: str  # the file to mutate
    tests: tuple[str, ...]  # globs, relative to the root: the relevant default-suite tests


TARGETS = (
    Target("division", "planners/division.py", ("tests/planners/*.py",)),
    Target("allocation", "planners/allocation.py", ("tests/planners/*.py",)),
    Target(
        "mission",
        "gcs_bridge/mavlink/mission.py",
        ("tests/gcs_bridge/test_mission_core.py", "tests/gcs_bridge/test_mission_fuzz.py",
         "tests/gcs_bridge/test_mission_rules.py", "tests/gcs_bridge/test_mut_*.py"),
    ),
    Target(
        "mesh_core",
        "gcs_bridge/mesh/core.py",
        ("tests/mesh/test_core.py", "tests/mesh/test_envelope.py",
         "tests/mesh/test_properties.py", "tests/mesh/test_mut_*.py"),
    ),
    Target(
        "envelope",
        "gcs_bridge/mesh/envelope.py",
        ("tests/mesh/test_core.py", "tests/mesh/test_envelope.py",
         "tests/mesh/test_properties.py", "tests/mesh/test_mut_*.py"),
    ),
    Target(
        "sitl_mission",
        "sitl_mock/mission.py",
        ("tests/sitl_mock/test_mission.py", "tests/sitl_mock/test_px4_mission.py",
         "tests/sitl_mock/test_ap_mission.py", "tests/sitl_mock/test_mut_*.py"),
    ),
)

# (module, function, line before, line after) -> why the mutant cannot be
# told apart from the original by any caller. Lines are stripped.
_DIV = "planners/division.py"
_ABSORB = "for n in sorted(topology.circle.get(m, frozenset()) & req_set, key=key):"
_ABSORB_ORDER = (
    "the order in which one centre takes its requesting neighbours does not matter: it "
    "absorbs all of them that are free, and `absorbed` is sorted on output"
)
_GRID = "other = grid.get((cx + dx, cy + dy))"
_GRID_WHY = "dx and dy run over -1, 0, 1: negating one visits the same nine cells"
EQUIVALENT: dict[tuple[str, str, str, str], str] = {
    (_DIV, "divide", _ABSORB, _ABSORB.replace("key=key", "key=None")): _ABSORB_ORDER,
    (_DIV, "divide", _ABSORB, _ABSORB.replace("key=key", "")): _ABSORB_ORDER,
    (_DIV, "neighbours_within", _GRID, _GRID.replace("cx + dx", "cx - dx")): _GRID_WHY,
    (_DIV, "neighbours_within", _GRID, _GRID.replace("cy + dy", "cy - dy")): _GRID_WHY,
}


def _tracked_files() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True,
    ).stdout.decode()
    return [p for p in out.split("\0") if p and (ROOT / p).is_file()]


def _copy_tree(dest: Path, rev: str | None) -> None:
    if rev is not None:  # the tree of a commit, e.g. to score the tests before a change
        archive = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return
    for rel in _tracked_files():
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def _configure(copy: Path, target: Target) -> list[str]:
    tests = sorted({str(p.relative_to(copy)) for g in target.tests for p in copy.glob(g)
                    if p.name.startswith("test_")})
    pyproject = copy / "pyproject.toml"
    text = re.sub(r"(?ms)^\[tool\.mutmut\].*?(?=^\[|\Z)", "", pyproject.read_text())
    text += (
        "\n[tool.mutmut]\n"
        'source_paths = ["planners", "gcs_bridge", "sitl_mock"]\n'
        'also_copy = ["config", "docs", "benchmarks", "README.md"]\n'
        f"only_mutate = {_toml_list([target.source])}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(tests)}\n"
        'pytest_add_cli_args = ["-p", "no:cacheprovider"]\n'
    )
    pyproject.write_text(text)
    return tests


_DIFF_LINE = re.compile(r"^([-+])(?![-+]{2} )(.*)$")


def _changed_lines(diff: str) -> tuple[str, str]:
    before, after = [], []
    for line in diff.splitlines():
        m = _DIFF_LINE.match(line)
        if m and not line.startswith(("---", "+++")):
            (before if m.group(1) == "-" else after).append(m.group(2).strip())
    return " / ".join(before), " / ".join(after)


def _function(mutant: str) -> str:
    name = mutant.rsplit("__mutmut_", 1)[0].rsplit(".", 1)[-1]
    return name.removeprefix("x_").replace("xǁ", "").replace("ǁ", ".")


def run_target(
    target: Target, workdir: Path, out: Path, rev: str | None = None
) -> dict[str, object]:
    copy = workdir / target.name
    if copy.exists():
        shutil.rmtree(copy)
    copy.mkdir(parents=True)
    _copy_tree(copy, rev)
    tests = _configure(copy, target)
    start = time.monotonic()
    log = out / f"{target.name}.log"
    with log.open("w") as fh:
        subprocess.run([str(MUTMUT), "run", "--max-children", "1"], cwd=copy, stdout=fh,
                       stderr=subprocess.STDOUT, check=False)
    elapsed = time.monotonic() - start
    listing = subprocess.run([str(MUTMUT), "results", "--all", "true"], cwd=copy,
                             capture_output=True, text=True, check=True).stdout
    status: dict[str, str] = {}
    for line in listing.splitlines():
        name, sep, st = line.strip().rpartition(": ")
        if sep and "__mutmut_" in name:
            status[name] = st
    module = target.source
    survivors: list[dict[str, str]] = []
    for name, st in sorted(status.items()):
        if st not in ("survived", "no tests"):
            continue
        diff = subprocess.run([str(MUTMUT), "show", name], cwd=copy, capture_output=True,
                              text=True, check=True).stdout
        before, after = _changed_lines(diff)
        func = _function(name)
        reason = EQUIVALENT.get((module, func, before, after))
        survivors.append({"mutant": name, "status": st, "function": func, "before": before,
                          "after": after, "equivalent": reason or "", "diff": diff})
    counts: dict[str, int] = {}
    for st in status.values():
        counts[st] = counts.get(st, 0) + 1
    total = len(status)
    killed = sum(counts.get(k, 0) for k in ("killed", "timeout", "segfault"))
    equivalent = sum(1 for s in survivors if s["equivalent"])
    alive = total - killed - equivalent
    score = killed / (total - equivalent) if total > equivalent else 1.0
    result: dict[str, object] = {
        "module": module, "tests": tests, "mutants": total, "killed": killed,
        "equivalent": equivalent, "survived": alive, "score": score, "counts": counts,
        "seconds": round(elapsed), "survivors": survivors,
    }
    (out / f"{target.name}.json").write_text(json.dumps(result, indent=1, ensure_ascii=False))
    with (out / f"{target.name}-survivors.txt").open("w") as fh:
        for s in survivors:
            tag = "EQUIVALENT: " + s["equivalent"] if s["equivalent"] else s["status"].upper()
            fh.write(f"# {tag}\n{s['diff']}\n")
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("modules", nargs="*", help="target names (default: all): "
                    + ", ".join(t.name for t in TARGETS))
    ap.add_argument("--workdir", type=Path, default=None,
                    help="where the copies go (default: a new temporary folder, removed after)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "mutation")
    ap.add_argument("--rev", default=None,
                    help="score the tree of this commit instead of the work tree")
    args = ap.parse_args(argv)
    chosen = [t for t in TARGETS if not args.modules or t.name in args.modules]
    unknown = set(args.modules) - {t.name for t in TARGETS}
    if unknown:
        ap.error(f"unknown module(s): {', '.join(sorted(unknown))}")
    args.out.mkdir(parents=True, exist_ok=True)
    keep = args.workdir is not None
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="uav-replan-mutation-"))
    rows = []
    try:
        for t in chosen:
            r = run_target(t, workdir, args.out, args.rev)
            rows.append(r)
            print(f"{t.name}: {r['killed']}/{r['mutants']} killed, {r['equivalent']} equivalent, "
                  f"{r['survived']} alive, score {100 * float(r['score']):.1f} % "  # type: ignore[arg-type]
                  f"({r['seconds']} s)", flush=True)
    finally:
        if not keep:
            shutil.rmtree(workdir, ignore_errors=True)
    print("\n| module | mutants | killed | equivalent | survived non-equivalent | score |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| `{r['module']}` | {r['mutants']} | {r['killed']} | {r['equivalent']} | "
              f"{r['survived']} | {100 * float(r['score']):.1f} % |")  # type: ignore[arg-type]
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
