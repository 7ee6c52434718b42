#!/usr/bin/env python3
"""The architecture's rules, checked without a build (CI runs it before the lints):

1. Crate arrows point down: each of our crates depends only on the crates of ours its role allows
   (the table below, docs in ARCHITECTURE.md). Nothing depends on `rig` but the test crate.
2. Dependencies stay where their role is: the command line, its console and progress (clap,
   ratatui, indicatif, tracing-subscriber) and anyhow in `rig` only; arrow and parquet in
   `dataset`; rapier in `sim`; rerun in `capture` (behind its feature). Dev-dependencies are free.
3. No file-level import circle in any crate (cycles.py).
4. No function outside tests over 150 lines.

In the style of rerun's forbidden-dependency script: a failure names the crate and the arrow.
"""
import json
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))

# Our crates and the crates of ours each may depend on (normal and build dependencies).
ALLOWED = {
    "retarget": set(),
    "calibration": set(),
    "drivers": {"calibration", "retarget"},  # camera sources render through calibration
    "sim": {"drivers", "retarget"},
    "episode": {"calibration", "retarget"},
    "dataset": {"episode", "sim", "retarget"},
    "capture": {"episode", "drivers", "calibration", "retarget"},
    "teleop": {"capture", "episode", "drivers", "calibration", "retarget"},
    "simrig": {"capture", "teleop", "episode", "sim", "drivers", "calibration", "retarget"},
    "experiments": {"simrig", "teleop", "dataset", "episode", "sim", "drivers", "retarget"},
    "rigfile": {"capture", "teleop", "drivers", "retarget"},
    "rig": {"experiments", "simrig", "rigfile", "capture", "teleop", "dataset", "episode", "sim",
            "drivers", "calibration", "retarget"},
    "rig-tests": None,  # the cross-crate scenarios: anything
}

# External crates and the only crates of ours that may depend on them.
PLACED = {
    "clap": {"rig"},
    "ratatui": {"rig"},
    "indicatif": {"rig", "calibration"},  # calibration's solver shows its own progress bar
    "tracing-subscriber": {"rig"},
    "anyhow": {"rig"},
    "arrow-array": {"dataset"},
    "arrow-schema": {"dataset"},
    "parquet": {"dataset"},
    "rapier3d": {"sim"},
    "rerun": {"capture"},
}

MAX_FUNCTION_LINES = 150


def metadata():
    out = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps", "--offline"],
        cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def check_dependencies(meta, failures):
    ours = {p["name"] for p in meta["packages"]}
    for package in meta["packages"]:
        name = package["name"]
        if name not in ALLOWED:
            failures.append(f"{name}: a crate of ours the architecture does not place "
                            f"(add it to scripts/architecture/check.py and ARCHITECTURE.md)")
            continue
        for dep in package["dependencies"]:
            if dep["kind"] == "dev":
                continue
            target = dep["name"]
            if target in ours:
                allowed = ALLOWED[name]
                if allowed is not None and target not in allowed:
                    failures.append(f"{name} -> {target}: this arrow is not in the architecture "
                                    f"({name} may depend on {', '.join(sorted(allowed)) or 'none of ours'})")
            elif target in PLACED and name not in PLACED[target] and name != "rig-tests":
                failures.append(f"{name} -> {target}: {target} belongs to "
                                f"{', '.join(sorted(PLACED[target]))} only")


def check_function_lengths(failures):
    fn = re.compile(r'\s*(pub(\([^)]*\))?\s+)?(async\s+)?(const\s+)?(unsafe\s+)?fn\s+(\w+)')
    for root, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in ("target", ".git", "node_modules", "tests", "benches")]
        for f in files:
            if not f.endswith(".rs"):
                continue
            path = os.path.join(root, f)
            lines = open(path, encoding="utf-8").read().split("\n")
            in_tests = False
            for i, line in enumerate(lines):
                if re.match(r"\s*#\[cfg\(test\)\]", line):
                    in_tests = True
                m = fn.match(line)
                if not m or in_tests:
                    continue
                depth, started, j = 0, False, i
                while j < len(lines):
                    s = re.sub(r'"(\\.|[^"\\])*"', '""', lines[j])
                    s = re.sub(r"'(\\.|[^'\\])'", "''", re.sub(r"//.*", "", s))
                    for ch in s:
                        if ch == "{":
                            depth += 1
                            started = True
                        elif ch == "}":
                            depth -= 1
                    if (started and depth <= 0) or (not started and s.rstrip().endswith(";")):
                        break
                    j += 1
                if j - i + 1 > MAX_FUNCTION_LINES:
                    rel = os.path.relpath(path, ROOT)
                    failures.append(f"{rel}:{i + 1}: fn {m.group(6)} is {j - i + 1} lines "
                                    f"(at most {MAX_FUNCTION_LINES}: name its steps)")


def main():
    failures = []
    check_dependencies(metadata(), failures)
    check_function_lengths(failures)
    cycles = subprocess.run([sys.executable, os.path.join(HERE, "cycles.py"), ROOT],
                            capture_output=True, text=True)
    if cycles.returncode != 0:
        failures += [line for line in cycles.stdout.splitlines() if line.strip()]
    for f in failures:
        print(f"architecture: {f}")
    if failures:
        sys.exit(1)
    print("architecture: crate arrows, placed dependencies, import circles and function lengths ok")


if __name__ == "__main__":
    main()
