"""Dependencies point one way: benchmarks -> predictors -> f1race_env; the environment never imports torch."""

import subprocess
import sys

ENV_MODULES = [
    "f1race_env",
    "f1race_env.sim",
    "f1race_env.parallel",
    "f1race_env.single",
    "f1race_env.render",
    "f1race_env.lidar",
    "f1race_env.racelines",
    "f1race_env.tracks",
]


def test_the_environment_never_imports_torch_or_the_predictors():
    code = (
        "import sys, importlib\n"
        f"for m in {ENV_MODULES!r}: importlib.import_module(m)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'predictors', 'benchmarks'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", out.stdout


def test_the_predictors_never_import_the_benchmarks():
    code = (
        "import sys, predictors, predictors.conformal\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'benchmarks')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", out.stdout
