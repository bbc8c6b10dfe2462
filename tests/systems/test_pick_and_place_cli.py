"""The pick-and-place's command line: every flag that takes a value is checked before the fit."""

import argparse

import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.cli_checks import PICK_AND_PLACE_RULES
from drake_lfd.systems.pick_and_place_cli import build_parser, check_run_modes

#: value flags checked elsewhere: the goal items and --swap's in prepare_task, --host by the viewer policy
CHECKED_ELSEWHERE = {"goal", "swap", "host"}


def test_every_value_flag_has_a_check():
    unchecked = [a.dest for a in build_parser()._actions
                 if isinstance(a, argparse._StoreAction) and a.choices is None
                 and a.dest not in PICK_AND_PLACE_RULES and a.dest not in CHECKED_ELSEWHERE]
    assert unchecked == []


def test_every_rule_is_a_flag():
    dests = {a.dest for a in build_parser()._actions}
    assert set(PICK_AND_PLACE_RULES) <= dests


@pytest.mark.parametrize("argv, message", [
    (["--interactive"], "--interactive: needs --realtime"),
    (["--interactive", "--realtime", "--no-meshcat"], "--interactive: the controls are on the Meshcat page"),
    (["--wait-for-start"], "--wait-for-start: the start button is on an --interactive run's page"),
    (["--allow-unreachable"], "--allow-unreachable: kinematic mode only"),
])
def test_modes_that_need_each_other(argv, message):
    with pytest.raises(DrakeLfdError, match=message):
        check_run_modes(build_parser().parse_args(argv))
    check_run_modes(build_parser().parse_args([]))  # the default run is fine
