"""The command-line checks: each rule refuses what it must, naming the flag, the value and what was expected."""

import io
import json
import math
import socket
import time

import pytest

from drake_lfd import checks
from drake_lfd.checks import (
    EXIT_OUTPUT_FAILED,
    Duration,
    InputFile,
    Number,
    OutputDir,
    OutputFile,
    Outputs,
    Seed,
    check_host,
    goal_schedule_times,
    run_main,
)
from drake_lfd.errors import DrakeLfdError
from drake_lfd.summary_json import dumps_strict, mark_undefined, strict_summary


@pytest.mark.parametrize("value", [0, -3, "nan", "inf", 1e12, "abc", None])
def test_duration_refuses_and_names_flag_value_and_range(value):
    with pytest.raises(DrakeLfdError, match=r"--duration: got .*expected a finite number > 0 and <= 86400 s"):
        Duration(optional=False)("--duration", value)


def test_numbers_pass_normalized():
    assert Duration()("--duration", None) is None
    assert Duration()("--duration", "2.5") == 2.5
    assert Seed()("--seed", 7) == 7 and isinstance(Seed()("--seed", 7.0), int)
    with pytest.raises(DrakeLfdError, match=r"--seed: got -1, expected an integer >= 0 and <= 4294967295"):
        Seed()("--seed", -1)
    with pytest.raises(DrakeLfdError, match=r"--seed"):
        Seed()("--seed", 2**32)
    with pytest.raises(DrakeLfdError, match=r"< 1"):
        Number(lo=0, hi=1, hi_open=True)("--f", 1.0)


def test_output_file_checks_create_nothing(tmp_path):
    target = tmp_path / "new" / "deeper" / "s.json"
    assert OutputFile(suffixes=(".json",))("--summary", str(target)) == target
    assert list(tmp_path.iterdir()) == []  # the probe left nothing, and made no directory


@pytest.mark.parametrize("make,match", [
    (lambda d: "/proc/x.html", r"--html: got '/proc/x.html', expected a writable location"),
    (lambda d: (d / "f").write_text("x") and str(d / "f" / "x.html"), r"'.*f' is not a directory"),
    (lambda d: str(d), r"expected a file, but it is a directory"),
])
def test_output_file_refused(tmp_path, make, match):
    with pytest.raises(DrakeLfdError, match=match):
        OutputFile()("--html", make(tmp_path))


def test_output_file_suffix_and_output_dir(tmp_path):
    with pytest.raises(DrakeLfdError, match=r"ending in \.json"):
        OutputFile(suffixes=(".json",))("--summary", str(tmp_path / "s.txt"))
    (tmp_path / "f").write_text("x")
    with pytest.raises(DrakeLfdError, match=r"--out: got .*expected a directory, but it is a file"):
        OutputDir()("--out", tmp_path / "f")
    with pytest.raises(DrakeLfdError, match=r"--out: got '/proc/c2d'"):
        OutputDir()("--out", "/proc/c2d")
    assert OutputDir()("--out", tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert not (tmp_path / "a").exists()


def test_input_file(tmp_path):
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)))
    (tmp_path / "latin.yaml").write_bytes("caf\xe9: 1\n".encode("latin-1"))
    (tmp_path / "empty.yaml").write_text("")
    rule = InputFile(text=True, what="YAML file")
    with pytest.raises(DrakeLfdError, match=r"binary data"):
        rule("--scenario", tmp_path / "bin.yaml")
    with pytest.raises(DrakeLfdError, match=r"UTF-8"):
        rule("--scenario", tmp_path / "latin.yaml")
    with pytest.raises(DrakeLfdError, match=r"empty"):
        rule("--scenario", tmp_path / "empty.yaml")
    with pytest.raises(DrakeLfdError, match=r"expected an existing YAML file"):
        rule("--scenario", tmp_path / "missing.yaml")
    with pytest.raises(DrakeLfdError, match=r"not a regular file"):
        rule("--scenario", tmp_path)


@pytest.mark.parametrize("host", ["localhost", "127.0.0.1", "::1", " localhost "])
def test_host_loopback_is_accepted_silently(host):
    err = io.StringIO()
    assert check_host(host, warn=err) == host.strip()
    assert err.getvalue() == ""


@pytest.mark.parametrize("host", ["0.0.0.0", "*", "::", "8.8.8.8"])
def test_host_beyond_loopback_needs_allow_remote(host):
    with pytest.raises(DrakeLfdError, match=r"--host: got .*expected a loopback .*--allow-remote"):
        check_host(host, warn=io.StringIO())


def test_host_all_interfaces_with_allow_remote_warns_about_authentication():
    err = io.StringIO()
    assert check_host("0.0.0.0", allow_remote=True, warn=err) == "0.0.0.0"
    assert "no authentication" in err.getvalue()


def test_host_not_of_this_machine_is_refused_even_with_allow_remote():
    with pytest.raises(DrakeLfdError, match=r"expected an address of this machine"):
        check_host("8.8.8.8", allow_remote=True, warn=io.StringIO())


def test_host_that_does_not_resolve_fails_at_once(monkeypatch):
    with pytest.raises(DrakeLfdError, match=r"--host: got 'no-such-host.invalid', expected a name"):
        check_host("no-such-host.invalid")

    def slow(*a, **k):  # a resolver that hangs (as a dead DNS server does)
        time.sleep(5)
        return []

    monkeypatch.setattr(socket, "getaddrinfo", slow)
    t0 = time.perf_counter()
    with pytest.raises(DrakeLfdError, match=r"did not resolve within 0.2 s"):
        check_host("slow.example", timeout=0.2)
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("times,match", [
    (["0", "abc"], r"'abc' is not a number"),
    (["0", "nan"], r"TIME >= 0"),
    (["-1"], r"TIME >= 0"),
    (["4", "2"], r"in time order"),
])
def test_goal_times(times, match):
    with pytest.raises(DrakeLfdError, match=match):
        goal_schedule_times("--goal", [f"s@{t}" for t in times], times)


def test_goal_times_pass_in_order():
    assert goal_schedule_times("--goal", ["a", "b@3", "c@3"], ["", "3", "3"]) == [0.0, 3.0, 3.0]


def test_strict_summary_turns_non_finite_into_null_with_a_reason():
    s = {"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -math.inf}, "ok": 1.5, "n": 3, "flag": True}
    mark_undefined(s, "slip", "the box was never held")
    out = strict_summary(s)
    assert out["a"] is None and out["b"] == [1.0, None] and out["c"] == {"d": None} and out["ok"] == 1.5
    assert out["undefined"]["slip"] == "the box was never held"
    assert set(out["undefined"]) == {"slip", "a", "b[1]", "c.d"}
    text = dumps_strict(s)

    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    assert json.loads(text, parse_constant=refuse)["a"] is None


def test_outputs_one_failure_keeps_the_others_and_the_status_says_so(tmp_path):
    out = Outputs(stream=io.StringIO())
    assert out.write("--html", tmp_path / "a.html", lambda p: p.write_text("a"))

    def fail(p):
        raise OSError(28, "No space left on device")

    assert not out.write("--trace", tmp_path / "t.csv", fail)
    assert out.write("--summary", tmp_path / "s.json", lambda p: p.write_text("{}"))
    assert (tmp_path / "a.html").exists() and (tmp_path / "s.json").exists()
    assert out.failed and "--trace" in out.failed[0] and "No space left" in out.stream.getvalue()
    assert out.status(0) == EXIT_OUTPUT_FAILED and out.status(3) == EXIT_OUTPUT_FAILED
    assert Outputs().status(3) == 3


def test_run_main_answers_a_user_error_with_status_2(capsys):
    def bad():
        raise DrakeLfdError("--x: got 1, expected 2")

    assert run_main(bad, prog="p") == 2
    assert capsys.readouterr().err == "p: error: --x: got 1, expected 2\n"
    assert run_main(lambda: 3, prog="p") == 3


def test_flag_names():
    assert checks.flag_name("box_width") == "--box-width"
