"""The TOML scanner finds each key where it is written, past strings, comments, inline
tables and arrays that span lines."""

from __future__ import annotations

import tomllib

from datafactory.tomlpos import Place, key_places, place_of

TEXT = """# [labels] in a comment
[run]
name = "a # [b]"   # kx = 1
seed=3
[scenes.procedural]
room_size_m = [
  1.0,  # min
  2.0,
]
[scenes]
files = ["a.obj", 'b[1].obj']
desc = \"\"\"
[labels]
kx = 5 \\\"\"\"
\"\"\"
"quoted key".x = {a = 1, b = [1, {c = 2}]}
[[flights.run]]
x = 1
[[flights.run]]
x = 2
labels.kx = 4
"""


def test_every_key_is_found_where_it_is_written():
    tomllib.loads(TEXT)  # the scanner only ever sees valid TOML
    places = key_places(TEXT)
    assert places[("run",)] == Place(2, 2, 2)
    assert places[("run", "name")] == Place(3, 1, 8)
    assert places[("run", "seed")] == Place(4, 1, 6)
    assert places[("scenes", "procedural")] == Place(5, 2, 2)
    assert places[("scenes", "procedural", "room_size_m", 1)] == Place(8, 3, 3)
    assert places[("scenes", "files", 1)] == Place(11, 19, 19)
    assert places[("scenes", "desc")].line == 12
    assert ("labels", "kx") not in places  # inside a string
    assert places[("scenes", "quoted key", "x", "b", 1, "c")] == Place(16, 35, 39)
    assert places[("flights", "run", 1, "x")] == Place(20, 1, 5)
    assert places[("flights", "run", 1, "labels", "kx")] == Place(21, 1, 13)


def test_a_path_without_a_place_takes_its_nearest_table():
    places = key_places("[labels]\nkx = 3\n")
    assert place_of(places, ("labels", "kx")) == (Place(2, 1, 6), True)
    assert place_of(places, ("labels", "missing")) == (Place(1, 2, 2), False)
    assert place_of(places, ("run",)) is None
