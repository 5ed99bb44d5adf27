"""`--publish`: make a finished run the repository's leaderboard.

Copies the run's figures to `benchmarks/results/figures/<profile>-<track>/`, its results to
`benchmarks/results/<profile>-<track>.json`, writes the repo-root `leaderboard.md` (linking those figures),
and puts the headline table into README.md between the `HEADLINE_START` and `HEADLINE_END` markers, so
that every number on the front page comes from the committed results (a test checks that it does).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from benchmarks.dataset import DEFAULT_TRACK
from benchmarks.run import report
from benchmarks.run.profiles import speeds_suffix
from benchmarks.run.store import read_json, write_json
from f1race_env.storage import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
RESULTS_DIR = ROOT / "benchmarks" / "results"
HEADLINE_START = "<!-- headline: written by `python -m benchmarks.run --publish` from benchmarks/results -->"
HEADLINE_END = "<!-- headline end -->"
#: The markers of the RL benchmark's section of leaderboard.md (`benchmarks.rl --publish` writes it, and a
#: publish of the harness keeps it).
RL_START = "<!-- rl: written by `python -m benchmarks.rl --publish` from benchmarks/results -->"
RL_END = "<!-- rl end -->"
#: The markers of the physics floor's section (`python -m benchmarks.floor --publish`).
FLOOR_START = "<!-- floor: written by `python -m benchmarks.floor --publish` from benchmarks/results -->"
FLOOR_END = "<!-- floor end -->"
#: The markers of the section on runs at other speed factors (`python -m benchmarks.run --speeds ... --publish`).
SPEEDS_START = "<!-- speeds: written by `python -m benchmarks.run --speeds ... --publish` from benchmarks/results -->"
SPEEDS_END = "<!-- speeds end -->"
SPEEDS_TITLE = "## At the paper's speeds: the rows the paper has, driven slower"
#: Sections of leaderboard.md that other commands write and a publish of the harness keeps, in this order.
KEPT_SECTIONS = ((SPEEDS_START, SPEEDS_END), (FLOOR_START, FLOOR_END), (RL_START, RL_END))


def run_name(results: dict) -> str:
    """`<profile>-<track>`, with `-speeds-<factors>` for a run that set its speed factors."""
    return f"{results['profile']}-{results['track']}{speeds_suffix(results['config'].get('speeds'))}"


def speeds_block(default_name: str, results_dir: Path = RESULTS_DIR) -> str | None:
    """The speeds section from the published runs of the same profile at other speed factors (any track; the
    default track's first) beside the published run `<default_name>.json` (None without such runs)."""
    default = read_json(results_dir / f"{default_name}.json")
    profile = default_name.split("-", 1)[0]
    runs = [read_json(f) for f in sorted(results_dir.glob(f"{profile}-*-speeds-*.json"))]
    runs = [r for r in runs if r is not None and r["profile"] == profile]
    if not runs:
        return None
    runs.sort(key=lambda r: (f"{r['profile']}-{r['track']}" != default_name, r["track"]))
    return "\n".join([SPEEDS_START, SPEEDS_TITLE, "", report.speeds_section(runs, default), SPEEDS_END])


def headline(results: dict, source: str) -> str:
    """The README's results block: the in-distribution table and where it comes from."""
    return "\n".join(
        [
            HEADLINE_START,
            f"In distribution, the paper's split (`{results['profile']}` profile, track `{results['track']}`, commit "
            f"`{results['commit']}`, {report.run_time(results, 0)} on {results['machine']['cpus']} CPUs; from "
            f"[`{source}`]({source})):",
            "",
            report.id_table(results),
            HEADLINE_END,
        ]
    )


def replace_block(text: str, start: str, end: str, block: str, append: bool = False) -> str:
    """`text` with the part from marker `start` to marker `end` replaced by `block` (which carries both markers);
    without the markers, `block` is appended (`append`) or ValueError is raised."""
    if start in text and end in text:
        before, rest = text.split(start, 1)
        return before + block + rest.split(end, 1)[1]
    if append:
        return text.rstrip("\n") + "\n\n" + block + "\n"
    raise ValueError(f"no markers {start!r} ... {end!r} to replace")


def find_block(text: str, start: str, end: str) -> str | None:
    """The part of `text` from marker `start` to marker `end`, both included, or None."""
    if start in text and end in text:
        return start + text.split(start, 1)[1].split(end, 1)[0] + end
    return None


def set_section(text: str, start: str, end: str, block: str) -> str:
    """`text` (a leaderboard) with its kept section (`start`, `end`) set to `block`: the `KEPT_SECTIONS` stand at
    the end, in their order, whichever command wrote them last."""
    blocks = {markers: find_block(text, *markers) for markers in KEPT_SECTIONS}
    for found in blocks.values():  # take every kept section out (the one being set too) ...
        if found is not None:
            text = text.replace(found, "")
    blocks[start, end] = block  # ... and put them back at the end, in order
    text = text.rstrip("\n")
    for markers in KEPT_SECTIONS:
        if blocks[markers] is not None:
            text += "\n\n" + blocks[markers]
    return text + "\n"


def update_readme(text: str, block: str) -> str:
    """`text` with the headline block replaced."""
    try:
        return replace_block(text, HEADLINE_START, HEADLINE_END, block)
    except ValueError:
        raise ValueError(f"README.md has no headline markers ({HEADLINE_START!r} ... {HEADLINE_END!r})") from None


def publish(out: Path, root: Path = ROOT) -> Path:
    """Publish the run in `out` (see the module docstring); returns the path of the results JSON. A run at
    other speed factors (`--speeds`) is published beside the run of its profile and track: its results and
    figures are copied, and it writes only the leaderboard's speeds section."""
    results = read_json(Path(out) / "results.json")
    if results is None:
        raise ValueError(f"{out} holds no results.json to publish")
    name = run_name(results)
    default_name = f"{results['profile']}-{results['track']}"
    results_dir = root / "benchmarks" / "results"
    figure_dir = results_dir / "figures" / name
    if figure_dir.exists():
        shutil.rmtree(figure_dir)
    figures = {}
    for caption, rel in results.get("figures", {}).items():
        target = figure_dir / Path(rel).name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(out) / rel, target)
        figures[caption] = target.relative_to(root).as_posix()
    results["figures"] = figures
    target = results_dir / f"{name}.json"
    write_json(target, results)
    board = root / "leaderboard.md"
    old = board.read_text() if board.exists() else ""
    if name != default_name:
        if not (results_dir / f"{default_name}.json").exists():  # another track: beside the default track's run
            default_name = f"{results['profile']}-{DEFAULT_TRACK}"
        atomic_write_text(board, set_section(old, SPEEDS_START, SPEEDS_END, speeds_block(default_name, results_dir)))
        return target
    text = report.render_leaderboard(results, figures)
    for start, end in KEPT_SECTIONS:  # the speeds, floor and RL benchmark sections
        kept = find_block(old, start, end)
        if kept is not None:
            text = set_section(text, start, end, kept)
    speeds = speeds_block(default_name, results_dir)  # against this run's tables now
    if speeds is not None:
        text = set_section(text, SPEEDS_START, SPEEDS_END, speeds)
    atomic_write_text(board, text)
    readme = root / "README.md"
    atomic_write_text(readme, update_readme(readme.read_text(), headline(results, target.relative_to(root).as_posix())))
    return target
