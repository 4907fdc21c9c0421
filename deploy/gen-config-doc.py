#!/usr/bin/env python3
"""Writes deploy/configs/README.md from the doc comments of the config structs.

Run it after changing a config field; tests/tests/cli.rs checks that every field of the
resolved configuration is documented there.
"""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
SECTIONS = [
    ("run", "learner/src/config.rs", "RunConfig"),
    ("actors", "learner/src/config.rs", "ActorsConfig"),
    ("schedule", "learner/src/config.rs", "ScheduleConfig"),
    ("acr", "learner/src/repr/config.rs", "AcrConfig"),
    ("dyne", "learner/src/repr/dyne/mod.rs", "DyneConfig"),
    ("cvae", "learner/src/repr/cvae.rs", "CvaeConfig"),
    ("plas", "learner/src/repr/plas.rs", "PlasConfig"),
    ("laser", "learner/src/repr/laser.rs", "LaserConfig"),
    ("pgra", "learner/src/repr/pgra.rs", "PgraConfig"),
    ("merlion", "learner/src/repr/merlion.rs", "MerlionConfig"),
    ("policy", "learner/src/config.rs", "PolicyConfig"),
    ("replay", "learner/src/replay.rs", "ReplayConfig"),
    ("td3", "learner/src/algo/td3/mod.rs", "Td3Config"),
    ("ddpg", "learner/src/algo/ddpg/mod.rs", "DdpgConfig"),
    ("sac", "learner/src/algo/sac/mod.rs", "SacConfig"),
    ("checkpoint", "learner/src/config.rs", "CheckpointConfig"),
    ("bridge", "learner/src/config.rs", "BridgeConfig"),
]


def fields(path, struct):
    text = (ROOT / path).read_text()
    start = text.index(f"pub struct {struct} {{")
    body = text[start:text.index("\n}\n", start)]
    out, doc = [], []
    for line in body.split("\n")[1:]:
        t = line.strip()
        if t.startswith("///"):
            doc.append(t[3:].strip())
        elif t.startswith("pub "):
            m = re.match(r"pub (\w+):\s*(.+),", t)
            out.append((m.group(1), m.group(2), " ".join(doc)))
            doc = []
        elif not t.startswith("#["):
            doc = []
    return out


def moved():
    """The `(old, new, when)` rows of `config::MOVED`."""
    text = (ROOT / "learner/src/config.rs").read_text()
    start = text.index("pub const MOVED: &[(&str, &str, &str)] = &[")
    body = text[start:text.index("];", start)]
    return re.findall(r'\("([\w.]+)", "([\w.]+)", "([^"]+)"\)', body)


def main():
    md = [
        "# Learner configuration",
        "",
        "A run is configured by one TOML file, `learner --config FILE`. Unknown fields are errors;",
        "every field is range-checked, and an error names the file, the field and what was expected.",
        "`learner --config FILE --check` prints the resolved configuration with every default and every",
        "derived value written out; `--set section.field=value` overrides any field (applied after the",
        "file, in order).",
        "",
        "| file | what |",
        "|---|---|",
        "| `quickstart.toml` | the README's main job: a short ACR-TD3 run that finishes in minutes |",
        "| `<task>.toml` | one per task of the paper, with the paper's settings (table 7, official TD3; stage 1, pre-training and the evaluation period derived from the budget, the paper's at the config's own budget), except `acr.latent_dim = 2·act_dim` and `acr.encoder_prediction_loss = true` on the reachers and arms (measured: ARCHITECTURE.md); `--set acr.encoder_prediction_loss=false --set acr.latent_dim=<act_dim>` gives the paper's |",
        "",
        "## The schedule derived from the budget",
        "",
        "With `schedule.from_budget = true` (the default), the fields of stage 1, pre-training and",
        "evaluation that the file and the `--set` overrides leave unset are derived from",
        "`run.total_env_steps` = `T` by the rules the experiment grids use (`learner/src/budget.rs`, the",
        "same code as `acr-grid`'s `schedule_from_budget`); a field set explicitly wins. With",
        "`P = clamp(T/20, 500, 10000)`:",
        "",
        "| field | derived value | at 3000 | at 100k | at ≥ 300k |",
        "|---|---|---|---|---|",
        "| `schedule.random_chunks` | `min(T/3, schedule.max_random_steps)` random steps as chunks of `acr.k` (1 for `identity` and the single-step `cvae`, `plas`, `laser`, `pgra`, `merlion`), at least 2 | 250 (k = 4) | 8333 | 10000 |",
        "| `schedule.eval_interval` | `clamp(T/20, 1000, 5000)` | 1000 | 5000 | 5000 |",
        "| `acr.pretrain_encoder_steps`, `acr.pretrain_decoder_steps` (`acr` only) | `P` | 500 | 5000 | 10000 |",
        "| `acr.range_batch_size` (`acr` only) | `clamp(T/30, 1000, 10000)` | 1000 | 3333 | 10000 |",
        "| `dyne.vae_steps` (`dyne` only) | `3900 · P / 10^4` (DynE's 3900 scaled as `T_E`) | 195 | 1950 | 3900 |",
        "| `dyne.decoder_steps` (`dyne` only) | `P` | 500 | 5000 | 10000 |",
        "| `dyne.marginal_batches` (`dyne` only) | `P / 10` | 50 | 500 | 1000 |",
        "| `dyne.stat_samples` (`dyne` only) | `clamp(T/30, 1000, 10000)` | 1000 | 3333 | 10000 |",
        "| `cvae.pretrain_steps` (`cvae` only) | `5000 · P / 10^4` (HyAR's 5000 scaled as `T_E`) | 250 | 2500 | 5000 |",
        "| `cvae.stat_samples` (`cvae` only) | `clamp(T/30, 1000, 10000)` | 1000 | 3333 | 10000 |",
        "| `plas.pretrain_steps` (`plas` only), `laser.pretrain_steps` (`laser` only), `pgra.pretrain_steps` (`pgra` only) | `P` | 500 | 5000 | 10000 |",
        "| `laser.stat_samples` (`laser` only) | `clamp(T/30, 1000, 10000)` | 1000 | 3333 | 10000 |",
        "| `merlion.pretrain_encoder_steps`, `merlion.pretrain_decoder_steps` (`merlion` only) | `P` | 500 | 5000 | 10000 |",
        "",
        "At `T ≥ 300k` these are the defaults (the paper's values, and DynE's official code's), which",
        "is why the task configs (5·10^5 and 10^6 steps) leave them out; `thrower.toml` sets",
        "`schedule.max_random_steps = 80000` for the paper's 10^4 chunks of `k = 8`. So",
        "`learner --config deploy/configs/thrower.toml --set run.total_env_steps=3000` is a short run:",
        "125 random chunks of 8, 500 + 500 pre-training steps, an evaluation every 1000 steps.",
        "`schedule.from_budget = false` gives the defaults whatever the budget.",
        "",
        "**A schedule must fit its budget.** Stage 1's random steps (`schedule.random_chunks` × the",
        "chunk length) must leave stage 2 at least one TD3 batch of steps: `random_chunks · k +",
        "replay.batch_size ≤ run.total_env_steps`. `--check` and every start refuse one that does not,",
        "naming the fields and by how many steps they are over. **A run stops at its budget**: chunks",
        "are stored and trained on while the run's environment steps are below `run.total_env_steps`,",
        "the chunk that reaches it is kept whole, later ones are dropped (`chunks_past_budget` in",
        "`summary.json`), so a finished run has `T ≤ env_steps ≤ T + k − 1`. An evaluation that falls",
        "due waits until the updates the replay ratio owes for the steps up to it are done.",
        "",
        "## Fields that moved",
        "",
        "A config that sets a field by its old name, in the file or by `--set`, is refused with an",
        "error that names the new place (`config::MOVED`); so is a run folder's `config.toml` (and a",
        "checkpoint) written before the move: such a run is not resumed by a later build. `acr-grid`",
        "reads committed cell folders written before with the fields under their new names.",
        "",
        "| old | new | since |",
        "|---|---|---|",
    ]
    md += [f"| `{old}` | `{new}` | {when} |" for old, new, when in moved()]
    md += [
        "",
        "## The fields",
        "",
        "Only `run.env` is required. The fields, with their documentation from the code",
        "(generated by `deploy/gen-config-doc.py`):",
        "",
    ]
    for section, path, struct in SECTIONS:
        md += [f"## `[{section}]`", "", "| field | type | meaning |", "|---|---|---|"]
        for name, ty, doc in fields(path, struct):
            doc = doc.replace("|", "\\|")
            md.append(f"| `{section}.{name}` | `{ty}` | {doc} |")
        md.append("")
    (ROOT / "deploy/configs/README.md").write_text("\n".join(md))


if __name__ == "__main__":
    main()
