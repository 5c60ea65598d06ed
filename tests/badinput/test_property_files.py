"""Property-based bad input (hypothesis, derandomized: the same examples every run, a fixed
budget): any one value of a shipped file replaced by a hostile one (NaN, inf, huge, negative,
a string, a list, a mapping, null), a key removed, or the file's text cut and spliced, is either
loaded or refused with a ``ConfigError`` whose message starts with the file's path; never
another exception (a TypeError, KeyError, AttributeError, RecursionError...).
"""

from __future__ import annotations

import copy

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.validate import ConfigError
from tests.badinput._files import BASE, ROOT, base_data, load, mutate

FAMILIES = sorted(BASE)
EXAMPLES = 40  # per family and property: 5 x 3 x 40 loads (~25 s)


def _leaves(data, prefix=""):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, f"{prefix}[{i}]")
        if not data:
            yield prefix
    else:
        yield prefix


LEAVES = {fam: sorted(_leaves(base_data(fam))) for fam in FAMILIES}
HOSTILE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([0, -1, -0.0, 1e308, -1e308, True, False, None, "", "nan", "1e9", [], {}, [1, 2], {"a": 1}]),
    st.text(max_size=12), st.lists(st.floats(allow_nan=True), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=3))
RELAXED = settings(max_examples=EXAMPLES, derandomize=True, deadline=None,
                   suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _loads_or_refuses(family, path) -> None:
    try:
        load(family, path)
    except ConfigError as exc:
        msg = str(exc)
        # the file itself, or the file it names (the controller file of a daemon config) when that one is bad
        assert exc.source and msg.startswith(f"{exc.source}: "), msg
        assert "Traceback" not in msg


@pytest.mark.parametrize("family", FAMILIES)
@RELAXED
@given(data=st.data())
def test_any_value_replaced_is_loaded_or_refused_naming_the_file(tmp_path, family, data):
    key = data.draw(st.sampled_from(LEAVES[family]), label="key")
    value = data.draw(HOSTILE, label="value")
    path = tmp_path / f"{family}.yaml"
    import yaml

    path.write_text(yaml.safe_dump(mutate(base_data(family), {key: value}), sort_keys=False))
    _loads_or_refuses(family, path)


@pytest.mark.parametrize("family", FAMILIES)
@RELAXED
@given(data=st.data())
def test_any_key_removed_or_section_replaced_is_loaded_or_refused(tmp_path, family, data):
    import yaml

    doc = base_data(family)
    sections = sorted(k for k, v in doc.items() if isinstance(v, dict))
    how = data.draw(st.sampled_from(["delete", "section"] if sections else ["delete"]), label="how")
    if how == "delete":
        key = data.draw(st.sampled_from(LEAVES[family]), label="key")
        if "[" in key.rsplit(".", 1)[-1]:
            key = key.rsplit("[", 1)[0]  # a list element: remove the whole list
        from tests.badinput._files import DELETE

        doc = mutate(doc, {key: DELETE})
    else:
        doc = copy.deepcopy(doc)
        doc[data.draw(st.sampled_from(sections), label="section")] = data.draw(HOSTILE, label="value")
    path = tmp_path / f"{family}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    _loads_or_refuses(family, path)


@pytest.mark.parametrize("family", FAMILIES)
@RELAXED
@given(data=st.data())
def test_the_text_cut_or_spliced_is_loaded_or_refused(tmp_path, family, data):
    text = (ROOT / BASE[family]).read_text()
    if family == "daemon":
        text = text.replace("../vehicle.yaml", str(ROOT / "configs/vehicle.yaml"))
    i = data.draw(st.integers(0, len(text)), label="at")
    j = data.draw(st.integers(i, min(len(text), i + 40)), label="to")
    insert = data.draw(st.sampled_from(["", ":", "- ", "\t", "{", "]", "&a ", "*a", "!!python/object:os.system ", "\n  x: 1",
                                        "\x00", "\ufeff"]), label="insert")
    path = tmp_path / f"{family}.yaml"
    path.write_text(text[:i] + insert + text[j:])
    _loads_or_refuses(family, path)
