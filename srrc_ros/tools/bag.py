"""srrc-bag: inspect and repair bags.

``srrc-bag info BAG [--json]``: topics, types, counts, rates, duration, stored metadata.
``srrc-bag recover BAG [-o OUT]``: rewrite a bag cut off by a crash (SIGKILL, power loss) from
its complete chunks into a valid bag directory (default ``BAG_recovered``).
"""

import argparse
import json
import sys

from srrc_ros.bag import reader


def format_info(summary):
    """Return ``srrc-bag info`` text for a :func:`srrc_ros.bag.reader.info` summary."""
    lines = [
        f"bag:       {summary['path']}",
        f"file:      {summary['file']}"
        + ('' if summary['complete'] else '   (INCOMPLETE: no summary; run srrc-bag recover)'),
        f"duration:  {summary['duration_s']:.3f} s",
        f"messages:  {summary['message_count']} in {summary['chunks']} chunks",
        f"metadata:  {', '.join(summary['metadata']) or '-'}",
        'topics:',
    ]
    width = max([len(t) for t in summary['topics']] + [5])
    for name, topic in summary['topics'].items():
        lines.append(f"  {name:<{width}}  {topic['count']:>8} msgs  {topic['rate_hz']:9.2f} Hz"
                     f"  {topic['type']}")
    return '\n'.join(lines)


def main(argv=None):
    """Entry point of ``srrc-bag``."""
    parser = argparse.ArgumentParser(prog='srrc-bag', description='Inspect and repair bags.')
    sub = parser.add_subparsers(dest='command', required=True)
    p_info = sub.add_parser('info', help='summarize a bag')
    p_info.add_argument('bag')
    p_info.add_argument('--json', action='store_true', help='print JSON')
    p_rec = sub.add_parser('recover', help='rewrite a truncated bag from its complete chunks')
    p_rec.add_argument('bag')
    p_rec.add_argument('-o', '--output', help='output bag directory')
    args = parser.parse_args(argv)
    if args.command == 'info':
        summary = reader.info(args.bag)
        print(json.dumps(summary, indent=2) if args.json else format_info(summary))
    else:
        out = reader.recover(args.bag, args.output)
        print(format_info(reader.info(out)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
