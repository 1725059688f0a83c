"""Markdown for the experiment results: numbers, tables and where they were made."""

import os
import platform
import time


def number(value, digits=2):
    """value with `digits` decimals; "n/a" for None (a metric with no labelled joint)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def markdown_table(header, rows):
    """A GitHub Markdown table: header [C] strings, rows [R][C] strings."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def provenance():
    """One sentence: the date and the machine (CPU count, platform) of the results."""
    return (f"Written {time.strftime('%Y-%m-%d %H:%M %Z')} on {os.cpu_count()} CPUs "
            f"({platform.platform()}).")


def train_cpus(records):
    """One sentence: on how many CPUs the records' train times were measured."""
    counts = sorted({record.get("train_cpus") for record in records}, key=str)
    named = " or ".join("an unrecorded number" if n is None else str(n) for n in counts)
    return (f"Train time: wall seconds of each run's training (steps and validation passes) on "
            f"{named} of the machine's {os.cpu_count()} CPUs (`--jobs` gives each run its "
            "share).")
