"""``cbf_safety compare``: the CBF filter against the SSM baseline on the same recordings."""

from __future__ import annotations

import csv

from cbf_safety.cli import main
from cbf_safety.experiment.compare import COLUMNS
from support.bags import BAGS, write_slice


def test_compare_writes_one_row_per_bag_and_method_and_the_cbf_keeps_clear(tmp_path, capsys):
    """Two bag slices, γ 5 and SSM: four CSV rows in the documented columns and the figure;
    the CBF rows without contact, every SSM contact with the arm at rest, and the CBF
    covering more of the line than SSM on each bag."""
    bags = [write_slice(BAGS / name, tmp_path / name, 4.0, 14.0)
            for name in ('walk_around', 'cross_path')]
    out = tmp_path / 'compare'
    assert main(['compare', *map(str, bags), '--gamma', '5', '--out', str(out)]) == 0
    with (out / 'compare.csv').open() as stream:
        rows = list(csv.DictReader(stream))
    assert tuple(rows[0]) == COLUMNS
    assert [(r['bag'], r['method'], r['gamma']) for r in rows] == [
        ('walk_around', 'cbf', '5.0'), ('walk_around', 'ssm', ''),
        ('cross_path', 'cbf', '5.0'), ('cross_path', 'ssm', '')]
    for cbf, ssm in (rows[0:2], rows[2:4]):
        assert int(cbf['collision_samples']) == 0 and float(cbf['min_distance_m']) > 0.0
        assert int(ssm['collision_samples']) == int(ssm['collision_samples_at_rest'])
        assert float(cbf['path_progress']) > float(ssm['path_progress'])
        assert float(ssm['time_at_rest']) > float(cbf['time_at_rest'])
    assert (out / 'compare.png').stat().st_size > 10_000
    assert 'SSM' in capsys.readouterr().out


def test_compare_refuses_a_missing_bag_with_one_line(tmp_path, capsys):
    assert main(['compare', str(tmp_path / 'nothing'), '--out', str(tmp_path / 'o')]) == 2
    assert 'bag not found' in capsys.readouterr().err
    assert not (tmp_path / 'o').exists()
