"""The Python API takes only what it documents: wrong types are the package's one-line errors naming the keyword,
a frozen scenario's arrays cannot be made writable again, and a recording's missing parents are created."""

from __future__ import annotations

import numpy as np
import pytest

import consensus_mj
from consensus_mj import BadInput, load_scenario, simulate, sweep


@pytest.mark.parametrize("call, words", [
    (lambda: simulate(123), "keyword scenario: expected a Scenario, a path or a bundled scenario's name, got 123"),
    (lambda: load_scenario(42), "load_scenario: expected a path or a bundled scenario's name, got int"),
    (lambda: simulate("paper-case2-dobc", "ideal", dobc="no"), "keyword dobc: expected True or False, got 'no'"),
    (lambda: simulate("paper-case2-dobc", plant=3), "keyword plant: expected a plant kind"),
    (lambda: sweep("paper-case2-dobc", seeds=5), "keyword seeds: expected a text such as '1-256' or a sequence"),
    (lambda: sweep("paper-case2-dobc", seeds=[True]), "keyword seeds: expected"),
    (lambda: sweep("paper-case2-dobc", set={"controller.gamma": 1.0}), "keyword set: controller.gamma: expected a list"),
    (lambda: sweep("paper-case2-dobc", set=[1]), "keyword set: expected a mapping"),
    (lambda: sweep("paper-case2-dobc", workers="2"), "keyword workers: expected an integer >= 1 or None, got '2' (of type str)"),
    (lambda: sweep("paper-case2-dobc", workers=0), "keyword workers: expected an integer >= 1 or None, got 0"),
    (lambda: sweep("paper-case2-dobc", seeds="3-1"), "keyword seeds: expected a range low-high"),
    (lambda: sweep("paper-case2-dobc", plant="nope"), "keyword plant: expected one of ideal, mujoco"),
    (lambda: sweep("paper-case2-dobc", set={"controller.gamma": [1e9]}, plant="ideal"),
     "keyword set controller.gamma=1000000000.0: expected a number"),
    (lambda: sweep("paper-case2-dobc", compare="yes"), "keyword compare: expected True or False"),
    (lambda: consensus_mj.execute("paper-case2-dobc"), "keyword prepared: expected a Prepared"),
])
def test_wrong_arguments_are_the_packages_one_line_error_naming_the_keyword(call, words):
    with pytest.raises(BadInput) as caught:
        call()
    assert words in str(caught.value) and "\n" not in str(caught.value) and "--" not in str(caught.value)


def test_a_frozen_scenarios_arrays_cannot_be_made_writable_and_arrays_given_are_validated():
    s = load_scenario("paper-case2-dobc")
    for array in (s.disturbance.W, s.disturbance.C, s.disturbance.xi0, s.observer.K, s.observer.W):
        with pytest.raises(ValueError):
            array.setflags(write=True)
        with pytest.raises(ValueError):
            array[...] = np.nan
    with pytest.raises(BadInput, match=r"disturbance.W\[0\]\[0\]: expected a finite number, got nan"):
        s.with_values({"disturbance.W": np.array([[np.nan, 2.0], [-2.0, 0.0]])})


def test_a_run_writes_its_recording_with_missing_parents_and_refuses_a_path_that_is_not_one(tmp_path):
    pytest.importorskip("rerun")
    run = simulate("paper-case2-dobc", "ideal", duration=0.5)
    target = tmp_path / "nope" / "deeper" / "a.rrd"
    assert run.recording(target) == target and target.stat().st_size > 0
    with pytest.raises(BadInput, match="keyword run_dir: expected a path, got None"):
        run.write(None)
    with pytest.raises(BadInput, match="keyword path: expected a path"):
        run.recording(3.5)
