"""The metric glossary: every metric a protocol shows is defined, with a unit from the known set."""

import pytest

from motionlearn.core import glossary
from motionlearn.study.protocols import PROTOCOLS


def test_every_protocol_metric_is_defined():
    # the study's protocols: plug-ins (family "other", e.g. tests/worker_protocols.py, registered when another
    # test file imports them) bring their own metrics
    missing = {
        name: [m for m in p.metrics if m not in glossary.GLOSSARY]
        for name, p in PROTOCOLS.items()
        if p.family != "other"
    }
    assert not {k: v for k, v in missing.items() if v}, missing


@pytest.mark.parametrize("entry", list(glossary.GLOSSARY.values()), ids=lambda m: m.name)
def test_entries_are_complete(entry):
    assert entry.unit in glossary.UNIT_WORDS, entry.unit
    assert entry.better in (None, "higher", "lower")
    assert entry.description and "\n" not in entry.description
    assert entry.label and "_" not in entry.label  # words, not the code name


def test_axis_label_and_json():
    dt = glossary.lookup("DT_m")
    assert dt.axis_label == "median distance to target DT_m (mu)"
    assert glossary.describe(["DT_m", "f_m"]) == [
        {
            "name": "DT_m",
            "label": "median distance to target",
            "description": dt.description,
            "unit": "mu",
            "better": "lower",
        },
        {
            "name": "f_m",
            "label": "median fitness",
            "description": glossary.lookup("f_m").description,
            "unit": "",
            "better": "higher",
        },
    ]


def test_unknown_metric_is_marked_undocumented():
    m = glossary.lookup("plugin_score")
    assert m.description.startswith("undocumented")
    assert m.axis_label == "plugin score (no unit)"
    assert glossary.legend_lines(["TS_Total"]) == [
        "TS_Total [samples]: samples finally in the training set (accepted targets) (higher is better)"
    ]
