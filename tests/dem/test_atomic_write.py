"""The atomic CSV writer: the csv module's own text, and no temporary file left behind."""

import csv

from dem.atomic_write import write_csv_atomic


def test_csv_is_what_dictwriter_writes_to_a_file(tmp_path):
    rows = [{"bed": "spheres 32k", "ns": 252.7, "note": 'a, "quoted" one'}, {"bed": "x", "ns": 1}]
    direct = tmp_path / "direct.csv"
    with open(direct, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    out = write_csv_atomic(tmp_path / "atomic.csv", rows)
    assert out.read_bytes() == direct.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic.csv", "direct.csv"]
    write_csv_atomic(out, rows[1:], fieldnames=["ns", "bed", "note"])
    assert out.read_text().splitlines()[0] == "ns,bed,note"
