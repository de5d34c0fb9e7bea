"""The single-model descriptor families read their preset and image handling from one table
(:data:`topobench.plugins.descriptors.published.PUBLISHED`)."""

import importlib

import pytest

from topobench.plugins.descriptors import catalog
from topobench.plugins.descriptors.base import OfficialDescriptor, Published
from topobench.plugins.descriptors.published import PUBLISHED

#: what each family's class said before the table (fixed input, interpolation, thumbnail side)
EXPECTED = {"netvlad": (None, "cubic", None), "boq": ((384, 384), "cubic", None), "imret": (None, "cubic", 1024),
            "salad": ((322, 322), "linear", None), "megaloc": (None, "cubic", None),
            "cricavpr": ((224, 224), "linear", None), "anyloc": (None, "cubic", 1024),
            "boq-dinov2": ((322, 322), "cubic", None)}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_each_family_class_reads_its_row(name):
    row = PUBLISHED[name]
    cls = catalog.family_of(name)
    assert cls.presets == {name: row.preset} and cls.presets[name] is row.preset is catalog.PRESETS[name]
    assert (cls.input_size, cls.interpolation, cls.max_side) == EXPECTED[name]
    assert cls.family == row.preset.family and cls.default_preset == name
    assert importlib.import_module(cls.__module__).PRESETS is cls.presets   # the module's public name


def test_the_table_covers_every_single_model_family():
    single = {f.default_preset for f in catalog.FAMILIES if len(f.presets) == 1}
    assert single == set(PUBLISHED)


def test_a_class_that_reads_a_row_cannot_also_set_what_the_row_sets():
    row = Published.of("x", "x", 8, "none", "x.pth", "nowhere", "MIT", input_size=(8, 8))
    with pytest.raises(TypeError, match="also sets input_size"):
        class Both(OfficialDescriptor, published=row):
            input_size = (16, 16)

    class Reader(OfficialDescriptor, published=row):
        pass

    assert Reader.presets == {"x": row.preset} and Reader.input_size == (8, 8) and Reader.family == "x"
