#!/usr/bin/env python3
"""Judges `isochron-experiments lemniscate` results by the verdict's rules, one results file
per model (`--results R.md`), one table row each: usable, or the rules it fails.

The rules (`tools/accept/src/acceptance.rs`): the shipped feedback's nominal tempo within
0.5 % and its time-aligned error within 1.2x the DMP's; under 150 N of force noise (the mean
over twelve seeds of 90 s, the error in 20 s windows) the tempo within 3.5 % and the error
within 1.6x the DMP's; slowed x0.5 the tempo within 0.5 % and the error within 1.2x; after the
6 s cut a peak speed of 0.5-1.2x the demonstration's.

    python3 tools/experiments/scripts/judge_lemniscate.py out/m1.md out/m2.md ...
"""
import re
import sys

PA, DMP = 'phase-amplitude, shipped feedback', 'DMP'
SCENARIOS = [('nominal', 0.005, 1.2), ('force noise N(0, 150 N)', 0.035, 1.6), ('slow motion ×0.5', 0.005, 1.2)]


def judge(path):
    rows = {}
    for line in open(path, encoding='utf-8'):
        c = [x.strip() for x in line.split('|')]
        if len(c) >= 7:
            rows[(c[1], c[2])] = c

    def aligned(c):
        m = re.search(r'time-aligned ([0-9.]+) mm', c[5])
        return float(m.group(1)) if m else float('inf')

    def period(c):
        m = re.search(r'period ([0-9.]+) s (?:from [a-z ]+ )?\(reference ([0-9.]+) s\)', c[5])
        return (float(m.group(1)), float(m.group(2))) if m else (float('nan'), 1.0)

    fails, figures = [], []
    for scenario, tempo, ratio in SCENARIOS:
        model, dmp = rows[(scenario, PA)], rows[(scenario, DMP)]
        p, reference = period(model)
        e = p / reference - 1
        if not abs(e) <= tempo:
            fails.append(f'{scenario} tempo')
        if not aligned(model) <= ratio * aligned(dmp):
            fails.append(f'{scenario} error')
        figures.append(f'{scenario}: {100 * e:+.2f} %, {aligned(model):.1f} / {aligned(dmp):.1f} mm')
    cut = rows[('control cut 6 s', PA)]
    recovery = float(re.search(r'peak speed after the cut ([0-9.]+)×', cut[5]).group(1))
    if not 0.5 <= recovery <= 1.2:
        fails.append('cut recovery')
    figures.append(f'cut {recovery:.2f}×')
    return ('usable' if not fails else 'NOT usable'), '; '.join(figures), ', '.join(fails) or '—'


if __name__ == '__main__':
    for path in sys.argv[1:]:
        verdict, figures, fails = judge(path)
        print(f'| {path} | {verdict} | {figures} | {fails} |')
