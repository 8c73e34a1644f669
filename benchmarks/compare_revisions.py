"""recsm-run as one revision of the code runs it beside another, in the same interleaved rounds. Not a test:

    python benchmarks/compare_revisions.py --before f2f9800 [--rounds 7] -- bundle --video artifacts/sample/stereo.mkv --no-png

Everything after `--` is recsm-run's command line, without --out (each run gets a fresh folder). The earlier revision
is checked out into a temporary git worktree (removed after) and both run as child processes with their own tree first
on PYTHONPATH, in alternating order, so the machine's drift falls on both alike; each round's ratio is taken within the
round. Reported: the whole run's wall time as a user sees it (start-up, decoding, inference, writing), the ratio
after / before per round and its median, and each child's peak resident memory. Prints a markdown table and writes it
to OUT/compare-revisions.md (with the CPU's name).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
RUN = "import sys; from recsm_export.cli.run import main; sys.argv[0] = 'recsm-run'; main()"


def timed_run(tree: Path, arguments: list[str], out: Path) -> tuple[float, float]:
    """(wall seconds, peak RSS MB) of one recsm-run with `tree`'s code."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryFile() as stderr:  # a file, not a pipe: a full pipe would stall the run being timed
        started = time.perf_counter()
        process = subprocess.Popen([sys.executable, "-c", RUN, *arguments, "--out", str(out)], cwd=ROOT, env=env,
                                   stdout=subprocess.DEVNULL, stderr=stderr)
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - started
        process.returncode = os.waitstatus_to_exitcode(status)
        stderr.seek(0)
        last = stderr.read().decode(errors="replace").strip().splitlines()[-1:]
    if process.returncode != 0:
        raise SystemExit(f"error: recsm-run at {tree} exited {process.returncode}: {last[0] if last else ''}")
    return wall, usage.ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="the earlier revision (any git revision)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    parser.add_argument("run", nargs=argparse.REMAINDER, help="-- then recsm-run's arguments")
    args = parser.parse_args()
    arguments = args.run[1:] if args.run[:1] == ["--"] else args.run
    if not arguments or "--out" in arguments:
        raise SystemExit("error: give recsm-run's arguments after --, without --out")
    revision = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.before], capture_output=True, text=True)
    if revision.returncode != 0:
        raise SystemExit(f"error: {args.before!r} is not a revision of this repository")
    after_label = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout
    after_label += " + uncommitted changes" if dirty.strip() else ""
    with tempfile.TemporaryDirectory() as tmp:
        before_tree = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(before_tree), args.before], check=True)
        try:
            trees = {"before": before_tree, "after": ROOT}
            rows = []
            timed_run(ROOT, arguments, Path(tmp) / "warm-up")  # the first run reads the bundle and libraries from disk
            for index in range(args.rounds):
                order = ["before", "after"] if index % 2 == 0 else ["after", "before"]
                rows.append({name: timed_run(trees[name], arguments, Path(tmp) / f"{name}-{index}") for name in order})
                print(f"round {index + 1}: before {rows[-1]['before'][0]:.2f} s, after {rows[-1]['after'][0]:.2f} s", file=sys.stderr)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before_tree)], check=False)
    ratios = [row["after"][0] / row["before"][0] for row in rows]
    table = "\n".join([
        f"# recsm-run at {revision.stdout.strip()} and at {after_label}",
        "",
        f"{cpu_name()}; {args.rounds} interleaved rounds (order alternating), each a whole run of "
        f"`recsm-run {' '.join(arguments)}`. `python benchmarks/compare_revisions.py --before {args.before} -- {' '.join(arguments)}`.",
        "",
        "| round | before s | after s | after / before | peak RSS before MB | peak RSS after MB |",
        "|---:|---:|---:|---:|---:|---:|",
        *(f"| {i + 1} | {row['before'][0]:.2f} | {row['after'][0]:.2f} | {ratio:.3f} | {row['before'][1]:.0f} | {row['after'][1]:.0f} |"
          for i, (row, ratio) in enumerate(zip(rows, ratios))),
        "",
        f"Median after / before: **{statistics.median(ratios):.3f}** (min {min(ratios):.3f}, max {max(ratios):.3f}); "
        f"best run before {min(r['before'][0] for r in rows):.2f} s, after {min(r['after'][0] for r in rows):.2f} s.",
        "",
    ])
    print(table)
    sys.path.insert(0, str(ROOT))
    from recsm_export.files.staging import write_file_atomically

    args.out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(args.out / "compare-revisions.md", table.encode())


if __name__ == "__main__":
    main()
