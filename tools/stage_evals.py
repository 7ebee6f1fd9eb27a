#!/usr/bin/env python3
"""Digest of a training log's stage-end evaluations, one line per head.

    zcat docs/results/train/log.jsonl.gz | tools/stage_evals.py > docs/results/train/stage_evals.txt
    tools/stage_evals.py runs/bridge/log.jsonl

Each line: stage, head, PIB overall and per task, the counterfactual check
(moved to the newly named candidate / stayed on the original target, over n
samples), and for the text baseline its accuracy and parse failures.
"""

import json
import sys


def pct(x):
    return "None" if x is None else f"{x:.1f}"


def line(stage, head):
    out = [f"{stage:<20} {head['head']:<10} PIB  {pct(head['pib'])}"]
    tasks = head.get("by_task") or {}
    out += [f"{task.split('_')[0] if not task.startswith('instructed_') else task} {pct(v['pib'])}"
            for task, v in sorted(tasks.items())]
    cf = head.get("counterfactual")
    if cf:
        out.append(f" counterfactual moved {pct(cf['moved'])}% stayed {pct(cf['stayed'])}% (n {cf['samples']})")
    if head.get("text_accuracy") is not None:
        out.append(f" text-acc {pct(head['text_accuracy'])}% parse-fail {pct(head['parse_failure_rate'])}%")
    return " ".join(out)


def main():
    source = open(sys.argv[1]) if len(sys.argv) > 1 else sys.stdin
    for n, raw in enumerate(source, 1):
        try:
            record = json.loads(raw)
        except json.JSONDecodeError as e:
            sys.exit(f"line {n}: not JSON: {e}")
        if "eval" in record:
            for head in record["eval"]["heads"]:
                print(line(record["stage"], head))


if __name__ == "__main__":
    main()
