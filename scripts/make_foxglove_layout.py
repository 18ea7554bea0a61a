#!/usr/bin/env python3
"""Write the Foxglove layout of the line (tank_foxglove.layout); a test checks the shipped one.

    scripts/make_foxglove_layout.py                      # docs/foxglove_layout.json, 3 tanks
    scripts/make_foxglove_layout.py --tanks 5 --out out/foxglove_5.json
"""
import argparse
from pathlib import Path
import sys

from tank_foxglove.layout import layout_json

DEFAULT_OUT = Path(__file__).resolve().parent.parent / 'docs' / 'foxglove_layout.json'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tanks', type=int, default=3)
    parser.add_argument('--out', type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.tanks < 1:
        parser.error('--tanks must be at least 1')
    args.out.write_text(layout_json(args.tanks))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
