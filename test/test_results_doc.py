"""docs/results.md's "Which claims hold" table is the one tools/claims_table.py writes from
the generated contrasts files under docs/results/: its means, Holm p and verdicts are the
study's, not typed."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))

import claims_table  # noqa: E402

CLAIMS = yaml.safe_load((ROOT / 'docs' / 'results' / 'claims.yaml').read_text())


def test_the_claims_table_in_the_doc_is_the_generated_one():
    proc = subprocess.run([sys.executable, str(ROOT / 'tools' / 'claims_table.py'), '--check'],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_generated_row_prints_its_contrast_file_and_nothing_else():
    row = CLAIMS[0]['rows'][0]
    with (ROOT / 'docs' / 'results' / f'{row["study"]}_contrasts.csv').open(newline='') as f:
        c = next(r for r in csv.DictReader(f) if r['contrast'] == row['contrast'])
    budget, a, b, p, verdict = claims_table.row_cells(row)
    assert budget == row['budget']
    assert abs(float(a.removesuffix(' m')) - float(c['mean_a'])) <= 5e-4
    assert abs(float(b.removesuffix(' m')) - float(c['mean_b'])) <= 5e-4
    assert abs(float(p) - float(c['p_holm'])) <= 0.05 * float(c['p_holm'])
    assert verdict.strip('*') == c['verdict']


def test_a_drifted_number_or_an_unknown_contrast_is_refused(tmp_path, monkeypatch):
    doc = claims_table.DOC.read_text()
    drifted = tmp_path / 'results.md'
    drifted.write_text(doc.replace('| **holds** |', '| not shown |', 1))
    monkeypatch.setattr(claims_table, 'DOC', drifted)
    assert claims_table.main(['--check']) == 1
    try:
        claims_table.row_cells({'budget': 'x', 'study': CLAIMS[0]['rows'][0]['study'],
                                'contrast': 'no_such_contrast'})
    except SystemExit as e:
        assert 'no_such_contrast' in str(e)
    else:
        raise AssertionError('an unknown contrast was accepted')
