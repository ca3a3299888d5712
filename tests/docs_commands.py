#!/usr/bin/env python3
"""Every cider command the README and docs/ show, run on reduced settings (docs/reliability.md).

A documented command must not break unnoticed. This collects each `build/cider ...` line of
the indented code blocks of README.md and docs/*.md (with its continuation lines) and:

- a synopsis (placeholders such as SCENE.gltf, optional [--flags], a|b choices): checks that
  the subcommand exists, names only options its --help lists, and that a choice list names
  exactly the values --help allows where --help lists them ({a,b});
- every --help text: the docs/ files it names exist;
- the registry tables of docs/fitting.md are `cider methods`' output;
- a concrete command: runs it, with the same options, on a reduced rig (two turntable angles,
  three lamps, 1 spp) and reduced sizes (atlas 8, DE budgets of 5 generations, sweeps cut to
  two values per axis, two calibration angles, plots drawn by the demo's run only), in a temporary folder standing for the repository's out/ and /tmp,
  and checks that it exits 0 and that a run or sweep wrote its report.

Usage: docs_commands.py CIDER_EXE   (from the repository root; the folder is removed on success)
"""
import glob
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

CIDER = os.path.abspath(sys.argv[1])
ROOT = os.getcwd()
PLACEHOLDER = re.compile(r"\[|\bSCENE\b|\bCAPTURE\b|\bFIT\b|\bDIR\b|S\.bin|RIG\.json|OTHER\.gltf|\bP\b|\.\.\.")


def documented_commands():
    """(file, line, command) for every build/cider line of an indented code block."""
    out = []
    for path in ["README.md"] + sorted(glob.glob("docs/*.md")):
        lines = open(path, encoding="utf-8").read().split("\n")
        i = 0
        while i < len(lines):
            raw = lines[i]
            text = raw.strip()
            if raw.startswith("    ") and re.match(r"^(\./)?build/cider\b", text):
                start = i
                while text.endswith("\\") and i + 1 < len(lines):
                    i += 1
                    text = text[:-1] + " " + lines[i].strip()
                out.append((path, start + 1, text))
            i += 1
    return out


def strip_comment(cmd):
    # "# ..." after the command, and a prose tail in parentheses ("(also ...)").
    cmd = re.sub(r"\s+#.*$", "", cmd)
    return re.sub(r"\s+\(also .*\)$", "", cmd).strip()


def subcommand(tokens):
    words = [t for t in tokens[1:] if not t.startswith("-")]
    sub = []
    for w in words[:2]:
        if w in ("render", "calibrate", "resample", "samples", "synth", "fit", "refine", "eval", "run", "sweep", "bench"):
            sub.append(w)
        else:
            break
    if sub[:1] == ["bench"] and len(words) > 1 and words[1] in ("render", "fit"):
        sub = ["bench", words[1]]
    if sub[:1] == ["samples"]:
        sub = ["samples", "synth"]
    return sub


def help_text(sub):
    r = subprocess.run([CIDER] + sub + ["--help"], capture_output=True, text=True)
    return r.returncode, r.stdout + r.stderr


def check_synopsis(cmd):
    tokens = re.findall(r"--[A-Za-z][\w-]*", cmd)
    sub = subcommand(["cider"] + cmd.replace("[", " ").replace("]", " ").split()[1:])
    code, text = help_text(sub)
    if code != 0:
        return "subcommand %r has no --help (exit %d)" % (" ".join(sub), code)
    missing = [t for t in set(tokens) if t not in ("--help", "--threads") and t not in text]
    if missing:
        return "options not in --help: " + ", ".join(sorted(missing))
    # A choice list (--method a|b|c) names exactly the values --help allows ({a,b,c}).
    for option, choices in re.findall(r"(--[A-Za-z][\w-]*)\s+([\w.-]+(?:\|[\w.-]+)+)", cmd):
        line = next((l for l in text.splitlines() if re.search(r"(^|[\s,])" + re.escape(option) + r"\b", l)), "")
        allowed = re.search(r"\{([^}]*)\}", line)
        if allowed and "->" not in allowed.group(1):  # a mapping ({auto->0}) is not a closed list
            listed, valid = set(choices.split("|")), set(allowed.group(1).split(","))
            if listed != valid:
                return "%s lists %s; --help allows %s" % (option, choices, "|".join(sorted(valid)))
    return ""


class Work:
    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="cider_docs_")
        self.rig = os.path.join(self.dir, "rig_small.json")
        self.document = ""
        rig = json.load(open(os.path.join(ROOT, "scenes/rig_default.json")))
        rig["turntable"]["angles_deg"] = rig["turntable"]["angles_deg"][::2][:2]
        rig["lamps"]["arm_angles_deg"] = rig["lamps"]["arm_angles_deg"][:1]
        rig["lamps"]["elevations_deg"] = [10, 40, 70]
        if isinstance(rig["lamps"]["intensity_W_per_sr"], list):
            rig["lamps"]["intensity_W_per_sr"] = rig["lamps"]["intensity_W_per_sr"][:3]
        rig["held_out"] = [{"turntable": 1, "camera": 1}]
        rig.setdefault("render", {})["spp"] = 1
        rig["calibration_target"]["spp"] = 16
        rig["calibration_target"]["turntable_angles_deg"] = [0, 180]  # every camera still sees boards
        json.dump(rig, open(self.rig, "w"), indent=1)
        for f in ("calibration_cube.gltf", "calibration_cube.bin"):  # named relative to the rig
            shutil.copy(os.path.join(ROOT, "scenes", f), self.dir)

    def path(self, p):
        # out/ is shared by all documents (the demo's folder is read by others); /tmp/X is
        # per document, as each document's commands are meant to be run together.
        if p.startswith("out/"):
            return os.path.join(self.dir, p)
        if p.startswith("/tmp/"):
            return os.path.join(self.dir, "tmp_" + self.document, p[5:])
        return p

    def sweep_file(self, path):
        cfg = json.load(open(path))
        here = os.path.dirname(os.path.abspath(path))
        if "scene" in cfg:
            cfg["scene"] = os.path.normpath(os.path.join(here, cfg["scene"]))
        cfg["rig"] = self.rig
        cfg["base"]["atlas"] = 8
        cfg["base"]["max_generations"] = 5
        cfg["grid"] = {k: v[:2] for k, v in cfg["grid"].items()}
        if "scene" in cfg["grid"]:  # a scene axis
            cfg["grid"]["scene"] = [os.path.normpath(os.path.join(here, p)) for p in cfg["grid"]["scene"]]
        out = os.path.join(self.dir, "sweep_" + os.path.basename(path))
        json.dump(cfg, open(out, "w"), indent=1)
        return out

    def reduce(self, tokens):
        """The command with its paths in the work folder and reduced sizes."""
        sub = subcommand(tokens)
        out, i = [CIDER], 1
        while i < len(tokens):
            t = tokens[i]
            nxt = tokens[i + 1] if i + 1 < len(tokens) else None
            if t == "--rig":
                i += 2
                continue
            if t == "--out" and nxt:
                mapped = self.path(nxt)
                if not os.path.isabs(mapped):
                    mapped = os.path.join(self.dir, mapped)
                out += [t, mapped]
                i += 2
                continue
            if t in ("--spp", "--views") and nxt and sub[:1] != ["render"]:
                out += [t, "1"]
                i += 2
                continue
            if t == "--atlas" and nxt:
                out += [t, "8"]
                i += 2
                continue
            if t == "--grid" and nxt:
                out += [t, "4"]
                i += 2
                continue
            if t == "--seed" and nxt == "S":
                out += [t, "1"]
                i += 2
                continue
            if "|" in t and not t.startswith("-"):
                t = t.split("|")[0]
            if t.endswith(".json") and sub == ["sweep"]:
                out.append(self.sweep_file(t))
                i += 1
                continue
            out.append(self.path(t) if not t.startswith("-") else t)
            i += 1
        for placeholder in ("F", "E"):
            out = [os.path.join(self.dir, placeholder) if t == placeholder else t for t in out]
        if sub[:1] in (["render"], ["run"]) or sub == ["bench", "render"]:
            out += ["--rig", self.rig]
        if sub == ["bench", "render"]:
            out += ["--repeats", "1"]
        # The surface part's default runs include the paper presets (up to 2000 generations):
        # their code is the fast presets' with larger budgets, so the reduced run takes those.
        parts = tokens[tokens.index("--parts") + 1].split(",") if "--parts" in tokens else ["all"]
        if sub == ["bench", "fit"] and "--runs" not in tokens and ("all" in parts or "surface" in parts):
            out += ["--runs", "lm:paper-ceramic", "jde:fast", "cider:fast"]
        if sub == ["run"] or (sub == ["fit"] and "lm" not in tokens):
            out += ["--max-generations", "5"]
        if sub == ["fit"] and "--min-samples" not in tokens:
            out += ["--min-samples", "5"]
        if sub == ["run"] and "--min-samples" not in tokens:
            out += ["--min-samples", "5"]
        # Plots are drawn by the demo's run only (the report tests check them); elsewhere they
        # were a third of a reduced run's time.
        if sub in (["run"], ["sweep"]) and self.document != "demo" and "--no-plots" not in tokens:
            out += ["--no-plots"]
        return out


SUBCOMMANDS = [[], ["render"], ["calibrate"], ["resample"], ["fit"], ["methods"], ["eval"], ["run"], ["sweep"],
               ["samples"], ["samples", "synth"], ["bench"], ["bench", "fit"], ["bench", "render"]]


def check_help_references():
    """Every docs/*.md file a --help text names exists."""
    problems = []
    for sub in SUBCOMMANDS:
        code, text = help_text(sub)
        if code != 0:
            problems.append("cider %s --help: exit %d" % (" ".join(sub), code))
        for doc in sorted(set(re.findall(r"docs/[\w-]+\.md", text))):
            if not os.path.exists(doc):
                problems.append("cider %s --help names %s, which does not exist" % (" ".join(sub), doc))
    return problems


def check_registry_tables():
    """docs/fitting.md shows the registered methods, presets and families as `cider methods` prints them."""
    r = subprocess.run([CIDER, "methods"], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        return ["cider methods: exit %d" % r.returncode]
    if r.stdout.strip() not in open("docs/fitting.md").read():
        return ["docs/fitting.md does not hold the output of `cider methods` (the registries changed?):\n" + r.stdout]
    return []


def main():
    work = Work()
    commands = documented_commands()
    failures, ran, checked = check_help_references() + check_registry_tables(), 0, 0
    # Producers first: the other commands read out/demo (scripts/demo) and out/smooth.
    demo = "build/cider run scenes/figurine.gltf --out out/demo --methods lm,jde:fast,cider:fast,cider:fast+normals,cider:fast+auto " \
           "--atlas 32 --cameras estimated --budget"
    ordered = [("scripts/demo", 0, demo)] + sorted(
        commands, key=lambda c: 0 if " run " in c[2] else 1 if " sweep " in c[2] else 2)
    seen = set()
    for path, line, raw in ordered:
        cmd = strip_comment(raw).replace("./build/cider", "build/cider")
        where = "%s:%d" % (path, line)
        if cmd in seen:  # the same command in several documents runs once
            continue
        seen.add(cmd)
        if PLACEHOLDER.search(cmd):
            checked += 1
            problem = check_synopsis(cmd)
            if problem:
                failures.append("%s: %s\n    %s" % (where, problem, cmd))
            continue
        tokens = shlex.split(cmd)
        work.document = os.path.basename(path).replace(".", "_")
        argv = work.reduce(tokens)
        t0 = time.time()
        r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
        ran += 1
        print("[%5.1f s] %s: %s" % (time.time() - t0, where, " ".join(argv[1:])), flush=True)
        if r.returncode != 0:
            failures.append("%s: exit %d\n    %s\n    %s" % (where, r.returncode, " ".join(argv),
                                                         (r.stdout + r.stderr).strip()[-1500:]))
            continue
        sub = subcommand(tokens)
        if "--slurm-dry-run" in tokens:  # prints the jobs, runs nothing
            if "submit.sh" not in r.stdout or "#SBATCH --array=0-" not in r.stdout:
                failures.append("%s: --slurm-dry-run printed no job arrays and submit.sh" % where)
        elif sub in (["run"], ["sweep"]):
            out_dir = argv[argv.index("--out") + 1]
            made = os.path.join(out_dir, "report.md" if sub == ["run"] else "sweep.csv")
            if not os.path.exists(made):
                failures.append("%s: exit 0 but no %s" % (where, made))
    print("%d documented commands run, %d synopses checked, %d failed" % (ran, checked, len(failures)))
    for f in failures:
        print("FAILED " + f)
    if failures:
        print("(work folder kept: %s)" % work.dir)
        return 1
    shutil.rmtree(work.dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
