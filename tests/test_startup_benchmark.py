"""The start-up benchmark's summary of repeated runs (``benchmarks/startup.py --repeat``)."""

from __future__ import annotations

from benchmarks.startup import _median_of, markdown


def test_the_median_of_each_field_and_the_runs_kept():
    runs = [{"first_step_s": 7.0, "whole_s": 12.0}, {"first_step_s": 9.5, "whole_s": 11.0},
            {"first_step_s": 8.0, "whole_s": 15.0}]
    assert _median_of(runs) == {"first_step_s": 8.0, "whole_s": 12.0, "all": runs}
    assert _median_of(runs[:1]) == runs[0]  # one run: no list beside it


def test_the_tables_show_the_medians_and_sum_only_the_phases():
    train = {"cold": {"first_step_s": 40.0, "whole_s": 50.0},
             "warm": _median_of([{"first_step_s": 7.0, "whole_s": 12.0}, {"first_step_s": 9.0, "whole_s": 14.0}])}
    predict = {"cold": {"whole_s": 9.0}, "warm": _median_of([{"whole_s": 4.0}, {"whole_s": 5.0}])}
    phases = {"cold": {"imports": 2.0, "compile": 30.0},
              "warm": _median_of([{"imports": 2.0, "compile": 3.0}, {"imports": 3.0, "compile": 4.0}])}
    text = markdown({"setting": {"config": "configs/demo.py"}, "env": {"cpu_model": "Some CPU"},
                     "rows": {"on": {"train": train, "predict": predict}}, "phases": phases})
    assert "| on | train | 40.0 | 50.0 | 8.0 | 13.0 |" in text
    assert "| on | predict | - | 9.0 | - | 4.5 |" in text
    assert "| warm | 2.5 | 3.5 | 6.0 |" in text
