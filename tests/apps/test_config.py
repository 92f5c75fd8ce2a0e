"""The Hydra apps' configs: typed schemas (a bad value is one line), app help, Hydra's conventions."""

import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dogbo.apps import _schema
from dogbo.apps._conf import config_dir, describe_type

APPS = ("run", "map", "elites", "sim")


def app(name, *args):
    return subprocess.run(
        [sys.executable, "-m", f"dogbo.apps.{name}", *args], capture_output=True, text=True, timeout=300
    )


def one_line(res):
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode != 0 and len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


@pytest.mark.parametrize(
    "name,override,key,expected",
    [
        ("run", "runs=abc", "runs", "an integer"),
        ("run", "perturbation=lots", "perturbation", "a number"),
        ("run", "refit_gate=maybe", "refit_gate", "true or false"),
        ("run", "map.grid_size=1.5", "map.grid_size", "an integer"),
        ("map", "workers=two", "workers", "an integer"),
        ("elites", "descriptor.bins.speed=x", "descriptor.bins.speed", "an integer"),
        ("sim", "duration_s=long", "duration_s", "a number"),
        ("sim", "params=[a,1]", "params[0]", "a number"),
    ],
)
def test_a_bad_type_is_one_line_naming_key_value_and_type(name, override, key, expected):
    line = one_line(app(name, override))
    value = override.split("=", 1)[1].strip("[]").split(",")[0]
    assert line.startswith(f"dogbo-{name}: error: {key} must be {expected}; got "), line
    assert value in line.partition("; got ")[2], line


def test_a_bad_value_in_a_sweep_fails_before_any_job():
    line = one_line(app("run", "-m", "runs=2,abc", "hydra.sweep.dir=/nonexistent/never"))
    assert "runs must be an integer" in line and "'abc'" in line


def test_an_unknown_key_is_one_line_with_the_closest_name():
    assert "there is no setting runz (did you mean runs?)" in one_line(app("run", "runz=3"))
    assert "did you mean map.source?" in one_line(app("run", "map.sourc=cache"))
    assert "+method.options.foo=1" in one_line(app("run", "method.options.foo=1"))  # a free-form section


def test_an_unknown_group_option_keeps_hydras_available_options():
    res = app("run", "method=bogus")
    assert res.returncode != 0 and "Available options in 'method'" in res.stderr and "adjusted_dog" in res.stderr
    res = app("sim", "controller=7d")
    assert res.returncode != 0 and "Available options in 'controller'" in res.stderr and "50d" in res.stderr


@pytest.mark.parametrize("name", APPS)
def test_help_says_what_the_app_does_with_examples(name):
    res = app(name, "--help")
    assert res.returncode == 0, res.stderr
    head, _, rest = res.stdout.partition("== Configuration groups ==")
    assert head.startswith(f"dogbo-{name}: ") and "Examples:" in head and f"\n  dogbo-{name} " in head
    assert "controller: 50d, 5d, 9d" in rest  # Hydra's own sections follow


@pytest.mark.parametrize("name", APPS)
def test_each_primary_config_is_its_schema(name):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(config_name=name)
    schema = _schema.SCHEMAS[f"{name}_schema"]
    assert OmegaConf.get_type(cfg) is schema
    assert not OmegaConf.missing_keys(cfg), f"conf/{name}.yaml leaves values unset"


def test_dogbo_sim_selects_the_controller_group():
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(config_name="sim", overrides=["controller=50d", "level=no_boom"])
    assert cfg.controller.name == "50d" and cfg.level == "no_boom"


def test_describe_type():
    from typing import Optional

    assert describe_type(int) == "an integer" and describe_type(bool) == "true or false"
    assert describe_type(list[float] | None) == "a list of numbers, or null"
    assert describe_type(Optional[str]) == "a string, or null"  # noqa: UP045 (the typing spelling too)
    assert describe_type(dict[str, int]) == "a mapping to integers"
