"""README.md as a newcomer meets it: short enough to be the manual, and every command in it real.

Every `python <path>.py ...` command the README shows (in its shell blocks and in inline code) must name a file
of this repo; a study's `--flag`s must be flags its script defines; and a Hydra app's overrides must compose
against the real configs (a sweep's first value, as its first job would). Composing costs milliseconds, so the
whole file runs in the default suite; the CLI tests run the apps themselves.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CONFIGS = ROOT / "configs"
MAX_LINES = 400
HYDRA_APPS = {"scripts/train.py": "train", "scripts/simulate.py": "simulate", "scripts/calibrate.py": "calibrate",
              "scripts/benchmark.py": "benchmark"}


def readme_commands(text: str) -> list[list[str]]:
    """The `python X.py ...` commands of a Markdown text, each split into words (comments dropped)."""
    lines = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, re.M | re.S):
        lines += block.replace("\\\n", " ").splitlines()
    lines += re.findall(r"`(python3? [^`]+)`", text)
    commands = []
    for line in lines:
        for part in line.split("&&"):  # the set-up lines chain pip and python
            words = shlex.split(part, comments=True)
            if len(words) >= 2 and words[0] in ("python", "python3") and words[1].endswith(".py"):
                commands.append(words[1:])
    return commands


COMMANDS = readme_commands(README)


def test_the_readme_is_short_enough_to_be_the_manual():
    n = len(README.splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines (at most {MAX_LINES}): move measured tables to docs/results/"


def test_the_command_finder_finds_what_a_reader_sees():
    # guards the test itself: a parser that found nothing would pass everything below
    found = readme_commands("```bash\npython a.py x=1 \\\n    y=2  # note\n```\nrun `python b.py --quick` here\n"
                            "```bash\npython3 -m venv .venv && pip install -e . && python c.py\n```\n")
    assert found == [["a.py", "x=1", "y=2"], ["c.py"], ["b.py", "--quick"]]
    scripts = {c[0] for c in COMMANDS}
    assert {"scripts/train.py", "scripts/simulate.py", "scripts/calibrate.py", "benchmarks/calibration_study.py"} \
        <= scripts


def test_every_readme_command_names_a_script_that_exists():
    missing = sorted({c[0] for c in COMMANDS if not (ROOT / c[0]).is_file()})
    assert not missing, f"README.md runs scripts that do not exist: {missing}"


def test_every_file_and_page_the_readme_names_exists():
    paths = set(re.findall(r"\b((?:scripts|benchmarks|tests|configs)/[\w/.-]+\.(?:py|yaml))", README))
    pages = {link.split("#")[0] for link in re.findall(r"\]\(((?:docs|configs)/[^)\s]+)\)", README)}
    assert len(paths) > 10 and len(pages) > 5
    missing = sorted(p for p in paths | pages if not (ROOT / p).is_file())
    assert not missing, f"README.md names files that do not exist: {missing}"


def test_every_flag_a_readme_command_gives_a_study_is_defined():
    for words in COMMANDS:
        if words[0] in HYDRA_APPS or not (ROOT / words[0]).is_file():
            continue
        source = (ROOT / words[0]).read_text()
        for flag in (w.split("=")[0] for w in words[1:] if w.startswith("--")):
            assert f'"{flag}"' in source, f"{' '.join(words)}: {words[0]} defines no {flag}"


def hydra_overrides(words: list[str]) -> list[str]:
    """The overrides a command's (first) job composes: no flags, no hydra.* settings, a sweep's first value."""
    out = []
    for w in words:
        if w.startswith("-") or w.startswith("hydra") or "=" not in w:
            continue
        key, value = w.split("=", 1)
        if "," in value and not value.startswith(("[", "{", "'")):
            value = value.split(",")[0]
        out.append(f"{key}={value}")
    return out


# each distinct composition once: `python scripts/train.py` and its `--help` compose the same config
HYDRA_COMMANDS = list({(c[0], *hydra_overrides(c[1:])): c for c in COMMANDS if c[0] in HYDRA_APPS}.values())


def test_every_readme_app_command_composes_against_the_real_configs():
    assert len(HYDRA_COMMANDS) > 10
    failures = []
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        for words in HYDRA_COMMANDS:
            try:
                compose(config_name=HYDRA_APPS[words[0]], overrides=hydra_overrides(list(words)))
            except Exception as err:  # every failing command is listed, not only the first
                failures.append(f"{' '.join(words)}: {type(err).__name__}: {err}")
            for launcher in (w.split("=", 1)[1] for w in words if w.startswith("hydra/launcher=")):
                known = launcher in ("basic", "joblib") or (CONFIGS / "hydra/launcher" / f"{launcher}.yaml").is_file()
                if not known:
                    failures.append(f"{' '.join(words)}: no launcher {launcher}")
    assert not failures, "\n".join(failures)
