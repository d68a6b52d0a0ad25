"""Every ``python -m pgnn.<cmd>`` line in README.md and docs/*.md still runs as written, so the docs cannot rot.

A command is a line in a fenced code block (backslash continuations joined). The Hydra apps
(``pgnn.train``, ``pgnn.generate``) are composed in-process with the line's overrides (``-m`` dropped, each
sweep at its first value), and every other choice of a swept config group must be one of the group's
configs, so a misspelt key, group or choice fails. The argparse commands (``pgnn.report``,
``pgnn.rollouts``, ``pgnn.export``, ``pgnn.bench``) are asked for ``--help`` once each, in this process
(they share one torch import), and it must list every flag a line uses (and a listed choice for its value).
Placeholders (``<run dir>``) are replaced by real values from ``PLACEHOLDERS``; a new one must be added there.
Links into other pages (``docs/x.md#anchor``, ``REPORT.md#anchor``) must point at a file and a heading that exist.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib
import io
import pathlib
import re
import shlex

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser

REPO = pathlib.Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
DOC_FILES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
HYDRA_APPS = {"pgnn.train": "train", "pgnn.generate": "generate", "pgnn.sensitivity": "sensitivity"}
ARGPARSE_COMMANDS = ("pgnn.report", "pgnn.rollouts", "pgnn.export", "pgnn.bench")
# What a reader types for each placeholder. Hydra needs a real value; argparse positionals are not run.
PLACEHOLDERS = {
    "<yours>": "debug",  # a SLURM partition
    "<id>": "2026-01-01_00-00-00_1a2b",  # a sweep's run id
    "<sweep>": "table1/2026-01-01_00-00-00_1a2b",
    "<sweep dir>": "outputs/multirun/table1/2026-01-01_00-00-00_1a2b",
    "<run dir>": "outputs/train/flat/pgnn/seed0/2026-01-01_00-00-00_1a2b",
    "<env>": "flat_horizontal",
    "<regime>": "smooth",
}
_COMMAND = re.compile(r"(?:^|\s)python3? -m (pgnn\.\w+)(.*)$")
_PLACEHOLDER = re.compile(r"<[^<>\s][^<>]*>")
_SHELL_END = {"|", "||", "&&", ";", ">", ">>", "2>", "&"}


@dataclasses.dataclass(frozen=True)
class Command:
    """One documented command: where it is, which pgnn module it runs, and its arguments."""

    where: str
    module: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.where}: python -m {self.module} {' '.join(self.args)}"


def _fenced_lines(text: str):
    """(line number, line) of every line inside a fenced code block, continuations joined."""
    inside, pending, start = False, "", 0
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            inside, pending = not inside, ""
            continue
        if not inside:
            continue
        if not pending:
            start = number
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        yield start, pending + line
        pending = ""


def _substitute(text: str) -> str:
    for placeholder, value in PLACEHOLDERS.items():
        text = text.replace(placeholder, value)
    left = _PLACEHOLDER.findall(text)
    if left:
        raise ValueError(f"placeholder {left[0]} has no value: add it to PLACEHOLDERS")
    return text


def _arguments(rest: str) -> tuple[str, ...]:
    """The words of a command line after the module: no comment, no shell tail, optional [...] opened."""
    words = []
    for word in shlex.split(rest, comments=True):
        if word in _SHELL_END:
            break
        if word == "...":  # "more of the same", as in `outputs/.../x.ckpt` it stays
            continue
        if word.startswith("["):  # an optional part: `[scenario=incline]`, `[--out DIR]`
            word = word[1:]
        if word.endswith("]") and "=[" not in word:
            word = word[:-1]
        if word:
            words.append(word)
    return tuple(words)


def commands_in(text: str, where: str) -> list[Command]:
    """Every ``python -m pgnn.<cmd>`` line in the fenced code blocks of ``text``."""
    found = []
    for number, line in _fenced_lines(text):
        match = _COMMAND.search(line)
        if match:
            found.append(Command(f"{where}:{number}", match.group(1), _arguments(match.group(2))))
    return found


def _documented() -> list[Command]:
    return [c for path in DOC_FILES for c in commands_in(path.read_text(), str(path.relative_to(REPO)))]


# -- Hydra apps ---------------------------------------------------------------------------------


@functools.cache
def _group_options(group: str) -> tuple[str, ...]:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return tuple(GlobalHydra.instance().config_loader().get_group_options(group))


@functools.cache
def _compose_problem(config_name: str, overrides: tuple[str, ...]) -> str | None:
    try:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            compose(config_name=config_name, overrides=list(overrides), return_hydra_config=True)
    except Exception as err:  # any composition error is the finding
        return f"{type(err).__name__}: {err}".splitlines()[0]
    return None


def first_choices(args: tuple[str, ...]) -> tuple[tuple[str, ...], list[tuple[str, str]]]:
    """The overrides with each sweep at its first value, and the other choices of each swept config group."""
    parsed = OverridesParser.create().parse_overrides(list(args))
    overrides, others = [], []
    for override in parsed:
        if not override.is_sweep_override():
            overrides.append(override.input_line)
            continue
        first, *rest = override.sweep_string_iterator()
        overrides.append(f"{override.get_key_element()}={first}")
        # A plain key's values are opaque to composition; a group's choices each name a config.
        if _group_options(override.key_or_group):
            others += [(override.key_or_group, choice) for choice in rest]
    return tuple(overrides), others


def _hydra_problems(command: Command) -> list[str]:
    args = [_substitute(a) for a in command.args if a not in ("-m", "--multirun")]
    flags = [a for a in args if a.startswith("-")]
    if flags:
        return [f"{command}: {flags[0]} is not a Hydra override this test knows"]
    overrides, others = first_choices(tuple(args))
    problem = _compose_problem(HYDRA_APPS[command.module], overrides)
    problems = [f"{command}: composing it fails: {problem}"] if problem else []
    for group, choice in others:
        if choice not in _group_options(group):
            problems.append(f"{command}: {group}/{choice} is not a config; {group} has {_group_options(group)}")
    return problems


# -- argparse commands ------------------------------------------------------------------------


@functools.cache
def _help_text(module: str) -> str:
    """What ``python -m <module> --help`` prints: its ``main(["--help"])``, run in this process."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            importlib.import_module(module).main(["--help"])
    except SystemExit as exit_:
        assert exit_.code == 0, f"python -m {module} --help exited with {exit_.code}"
    return out.getvalue()


def flag_problems(command: Command, help_text: str) -> list[str]:
    """Flags of ``command`` that ``help_text`` does not list, and values outside a flag's listed choices."""
    problems = []
    args = list(command.args)
    for i, arg in enumerate(args):
        if not arg.startswith("--"):
            continue
        flag, _, inline = arg.partition("=")
        listed = re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])(?: \{{([^}}]*)\}})?", help_text)
        if not listed:
            problems.append(f"{command}: {flag} is not in `python -m {command.module} --help`")
            continue
        value = inline or (args[i + 1] if i + 1 < len(args) and not args[i + 1].startswith("-") else None)
        allowed = listed.group(1)
        if allowed and value is not None and value not in allowed.split(","):
            problems.append(f"{command}: {flag} {value}: not one of {{{allowed}}}")
    return problems


def _argparse_problems(command: Command) -> list[str]:
    for arg in command.args:
        _substitute(arg)  # an unknown placeholder is reported even where argparse would not read it
    return flag_problems(command, _help_text(command.module))


def problems(command: Command) -> list[str]:
    """What is wrong with one documented command (empty: it composes / its flags exist)."""
    if command.module in HYDRA_APPS:
        return _hydra_problems(command)
    if command.module in ARGPARSE_COMMANDS:
        return _argparse_problems(command)
    return [f"{command}: pgnn has no command {command.module}"]


# -- the documented commands --------------------------------------------------------------------

DOCUMENTED = _documented()


@pytest.mark.parametrize("command", DOCUMENTED, ids=[c.where for c in DOCUMENTED])
def test_documented_command_runs_as_written(command):
    assert problems(command) == []


def test_every_command_is_documented_and_found():
    modules = {c.module for c in DOCUMENTED}
    assert modules == set(HYDRA_APPS) | set(ARGPARSE_COMMANDS)
    assert {c.where.split(":")[0] for c in DOCUMENTED} >= {"README.md", "docs/study.md", "docs/sweeps.md"}


# -- the checker can fail -------------------------------------------------------------------------


def _one(line: str) -> Command:
    (command,) = commands_in(f"```bash\n{line}\n```\n", "test")
    return command


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("python -m pgnn.train trainer.max_epoch=3", "trainer.max_epoch"),  # misspelt key
        ("python -m pgnn.train scenario=flatt", "scenario/flatt"),  # misspelt group choice
        ("python -m pgnn.train -m regime=smooth,frction seed=0,1", "regime/frction"),  # a later sweep choice
        ("python -m pgnn.train hydra/launcher=ensemble hydra.launcher.njobs=2", "njobs"),  # the plugin's keys
        ("python -m pgnn.generate env=flat_horizontal env.period=1", "env.period"),
        ("python -m pgnn.report outputs/x --outt docs", "--outt"),  # misspelt flag
        ("python -m pgnn.export x.ckpt --format onx", "onx"),  # a value outside the choices
        ("python -m pgnn.bench --skip training --quik", "--quik"),
        ("python -m pgnn.train hydra.launcher.partition=<theirs>", "<theirs>"),  # unknown placeholder
        ("python -m pgnn.trian", "no command"),
    ],
)
def test_a_bad_line_fails(line, expected):
    try:
        found = problems(_one(line))
    except ValueError as err:
        found = [str(err)]
    assert found, line
    assert expected in found[0]


def test_good_lines_pass_and_are_read_as_a_shell_would():
    joined = commands_in(
        "```bash\npython -m pgnn.train -m regime=smooth,fast \\\n    scenario=flat   # comment\n```\n", "t"
    )
    assert [c.args for c in joined] == [("-m", "regime=smooth,fast", "scenario=flat")]
    assert joined[0].where == "t:2"
    command = _one("python -m pgnn.train -m +search=lambda [scenario=incline] env=x ... # Optuna")
    assert command.args == ("-m", "+search=lambda", "scenario=incline", "env=x")
    assert _one("python -m pgnn.generate env.plane.friction=[0.3,0.005,0.0001]").args[0].endswith("0.0001]")
    assert commands_in("python -m pgnn.train scenario=flatt\n", "prose, not a code block") == []
    assert problems(_one("python -m pgnn.train -m scenario=flat,incline seed=0,1 hydra/launcher=ensemble")) == []


# -- links between the pages ------------------------------------------------------------------------

_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: pathlib.Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_anchor(m) for m in re.findall(r"^#+ (.+)$", text, flags=re.M)}


@pytest.mark.parametrize("page", DOC_FILES, ids=[str(p.relative_to(REPO)) for p in DOC_FILES])
def test_links_point_at_existing_pages_and_headings(page):
    broken = []
    for target in _LINK.findall(page.read_text()):
        if "://" in target:
            continue
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        missing_heading = path.exists() and anchor and path.suffix == ".md" and anchor not in _anchors(path)
        if not path.exists() or missing_heading:
            broken.append(target)
    assert broken == []


def test_anchor_rule_matches_github():
    assert _anchor("Table 1 — learning discontinuous dynamics (regime `smooth`)") == (
        "table-1--learning-discontinuous-dynamics-regime-smooth"
    )
    assert _anchor("Sweeps in groups: `hydra/launcher=ensemble`") == "sweeps-in-groups-hydralauncherensemble"
