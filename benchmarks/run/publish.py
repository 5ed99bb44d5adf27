"""`--publish`: make a finished run the repository's leaderboard.

Copies the run's figures to `benchmarks/results/figures/<profile>-<track>/`, its results to
`benchmarks/results/<profile>-<track>.json`, writes the repo-root `leaderboard.md` (linking those figures),
and puts the headline table into README.md between the `HEADLINE_START` and `HEADLINE_END` markers, so
that every number on the front page comes from the committed results (a test checks that it does).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from benchmarks.run import report
from benchmarks.run.store import read_json, write_json
from f1race_env.storage import atomic_write_text

ROOT = Path(__file__).resolve().parents[2]
RESULTS_DIR = ROOT / "benchmarks" / "results"
HEADLINE_START = "<!-- headline: written by `python -m benchmarks.run --publish` from benchmarks/results -->"
HEADLINE_END = "<!-- headline end -->"


def run_name(results: dict) -> str:
    return f"{results['profile']}-{results['track']}"


def headline(results: dict, source: str) -> str:
    """The README's results block: the in-distribution table and where it comes from."""
    return "\n".join(
        [
            HEADLINE_START,
            f"In distribution, the paper's split (`{results['profile']}` profile, track `{results['track']}`, commit "
            f"`{results['commit']}`, {results['duration_s'] / 60:.0f} min on {results['machine']['cpus']} CPUs; from "
            f"[`{source}`]({source})):",
            "",
            report.id_table(results),
            HEADLINE_END,
        ]
    )


def update_readme(text: str, block: str) -> str:
    """`text` with the headline block replaced (or inserted after the placeholder line of a new README)."""
    if HEADLINE_START in text and HEADLINE_END in text:
        before, rest = text.split(HEADLINE_START, 1)
        after = rest.split(HEADLINE_END, 1)[1]
        return before + block + after
    raise ValueError(f"README.md has no headline markers ({HEADLINE_START!r} ... {HEADLINE_END!r})")


def publish(out: Path, root: Path = ROOT) -> Path:
    """Publish the run in `out` (see the module docstring); returns the path of the results JSON."""
    results = read_json(Path(out) / "results.json")
    if results is None:
        raise ValueError(f"{out} holds no results.json to publish")
    name = run_name(results)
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
    atomic_write_text(root / "leaderboard.md", report.render_leaderboard(results, figures))
    readme = root / "README.md"
    atomic_write_text(readme, update_readme(readme.read_text(), headline(results, target.relative_to(root).as_posix())))
    return target
