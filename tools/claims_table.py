#!/usr/bin/env python3
"""The "Which claims hold" table of docs/results.md, from docs/results/claims.yaml and the
generated contrasts files beside it: each generated row prints its contrast's two means, its
Holm-adjusted p and its verdict as `quad-rl experiment` wrote them, so none of those numbers
is typed by hand. The table sits between two comment lines in docs/results.md (START, END).

    python tools/claims_table.py            # rewrite the table in docs/results.md
    python tools/claims_table.py --check    # exit 1 when the table differs from the files
"""

from __future__ import annotations

import argparse
import csv
import functools
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'docs' / 'results'
DOC = ROOT / 'docs' / 'results.md'
START = '<!-- claims table: written by tools/claims_table.py from docs/results/claims.yaml -->'
END = '<!-- end of claims table -->'
HEADER = ['| claim | budget | a | b | Holm p | verdict |', '|---|---|---:|---:|---:|---|']


@functools.cache
def _contrasts(study: str) -> dict[str, dict]:
    """A study's contrasts file, by contrast name (read once, however many rows cite it)."""
    with (RESULTS / f'{study}_contrasts.csv').open(newline='') as f:
        return {row['contrast']: row for row in csv.DictReader(f)}


def _contrast(study: str, name: str) -> dict:
    if name not in _contrasts(study):
        raise SystemExit(f'claims_table: no contrast {name!r} in '
                         f'{(RESULTS / f"{study}_contrasts.csv").relative_to(ROOT)}')
    return _contrasts(study)[name]


def _verdict(verdict: str) -> str:
    return f'**{verdict}**' if verdict in ('holds', 'contradicted') else verdict


def row_cells(row: dict) -> list[str]:
    """A row's budget, a, b, Holm p and verdict cells."""
    if 'contrast' not in row:
        return [row['budget'], '', '', '', row['verdict']]
    c = _contrast(row['study'], row['contrast'])
    return [row['budget'], f'{float(c["mean_a"]):.3f} m', f'{float(c["mean_b"]):.3f} m',
            f'{float(c["p_holm"]):.2g}', _verdict(c['verdict'])]


def table(claims: list[dict]) -> list[str]:
    """The table's lines: the claim in the first of its rows only."""
    lines = list(HEADER)
    for claim in claims:
        for i, row in enumerate(claim['rows']):
            cells = [claim['claim'] if i == 0 else ''] + row_cells(row)
            lines.append('|' + '|'.join(f' {c} ' if c else ' ' for c in cells) + '|')
    return lines


def replaced(doc: str, lines: list[str]) -> str:
    """The document with the lines between START and END replaced by ``lines``."""
    head, sep, rest = doc.partition(START + '\n')
    _, sep_end, tail = rest.partition(END)
    if not sep or not sep_end:
        raise SystemExit(f'claims_table: {DOC.relative_to(ROOT)} lacks the lines {START!r} '
                         f'and {END!r} around the table')
    return head + START + '\n' + '\n'.join(lines) + '\n' + END + tail


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='exit 1 when the table in docs/results.md is not the generated one')
    args = parser.parse_args(argv)
    claims = yaml.safe_load((RESULTS / 'claims.yaml').read_text())
    doc = DOC.read_text()
    new = replaced(doc, table(claims))
    if args.check:
        if new != doc:
            print('claims_table: the table in docs/results.md differs from what '
                  'docs/results/claims.yaml and the contrasts files give; run '
                  'python tools/claims_table.py')
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == '__main__':
    sys.exit(main())
