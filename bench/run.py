"""
Run every benchmark of the project; print one table and write ``bench/results.json``.

Usage: ``make bench`` (or ``.venv/bin/python -m bench.run [--quick] [--only NAME]``).
"""

import argparse
import importlib
import json
import os
import platform
import sys
import time

BENCHMARKS = ('bench_core', 'bench_lockstep', 'bench_plant', 'bench_nodes', 'bench_sweep',
              'bench_firmware', 'bench_identify',
              'bench_batch', 'bench_batch_controller', 'bench_montecarlo')  # issue 13


def main(argv=None) -> int:
    """Run the benchmarks; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='shorter runs, rougher figures')
    parser.add_argument('--only', choices=BENCHMARKS, action='append',
                        help='run only this benchmark (repeatable)')
    parser.add_argument('--out', default=os.path.join(os.path.dirname(__file__),
                                                      'results.json'))
    arguments = parser.parse_args(argv)
    figures = []
    for name in arguments.only or BENCHMARKS:
        module = importlib.import_module(f'bench.{name}')
        started = time.perf_counter()
        results = module.run(quick=arguments.quick)
        print(f'{name}: {time.perf_counter() - started:.1f} s', file=sys.stderr)
        figures.extend(results)
    width = max(len(figure.name) for figure in figures)
    print(f'{"figure":{width}s}  {"value":>12s}  {"unit":10s}  {"baseline":>12s}  target')
    for figure in figures:
        baseline = '' if figure.baseline is None else f'{figure.baseline:12.4g}'
        print(f'{figure.name:{width}s}  {figure.value:12.4g}  {figure.unit:10s}  '
              f'{baseline:>12s}  {figure.target}')
    document = {
        'machine': {'python': platform.python_version(), 'cpus': os.cpu_count(),
                    'platform': platform.platform()},
        'figures': [figure.as_dict() for figure in figures],
    }
    with open(arguments.out, 'w', encoding='utf-8') as stream:
        json.dump(document, stream, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
