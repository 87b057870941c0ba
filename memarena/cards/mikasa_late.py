"""mikasa-late: memarena's own late-cue variant of MIKASA-Robo's ``-Long`` colour tasks (not a MIKASA protocol).

On every ``mikasa-long`` task the cue starts at step 0, so frame 0, which retrieval's uniform picks
always include, holds it: those tasks give a budget of 8 frames no reason to lose the evidence. In
this variant the table is empty for a *lead* of ``L`` steps before the cue, so the cue falls at a
random time after the start and a budget of uniform picks misses it on a share of decisions that
``memarena.reference.mechanism.retrieval_coverage`` measures, while native's window (60 s, 120
frames) holds the whole episode.

A task ``late/<MIKASA id>`` is MIKASA's own env ``<MIKASA id>`` (``mikasa_robo_suite``, unchanged:
scene, colours, cue and delay lengths, success rule) behind a lead, built by
``memarena.adapters.mikasa_late``:

* **How the seeds draw the cue time.** Episode ``i`` has seed ``4242424242 + i`` (as ``mikasa-long``);
  MIKASA's env draws everything it draws for that seed exactly as the base task does, and the lead is
  drawn from the seed alone, apart from MIKASA's generators: ``L = lead_steps(seed)`` =
  ``numpy.random.default_rng([seed, LEAD_SALT]).integers(50, 251)``, uniform on 50–250 steps
  (2.5–12.5 s at 20 Hz). The cue is shown on steps ``[L, L + cue)``, the empty delay follows, the
  cubes return at ``L + cue + empty``.
* **Step limit**: the base task's plus the longest lead (250), so the answer phase keeps the time it
  has on the base task: RememberColor3-Long 600 + 250 = 850, BunchOfColors3-Long 700 + 250 = 950.
* The two bases have the card's shortest cues (10–100 steps: a cue of 1–10 samples at f_v = 2 fps).
* Memory configuration: ``mikasa-long``'s (``LONG_MEMORY``: T_w = 60 s, f_v = 2 fps, K = 120,
  stride 10) and the base task's memory query, so one set of readers can read both suites
  (``checkpoints="mikasa-long"``). The shipped ``mikasa-long-<memory>.pt`` readers were trained on
  ``mikasa-long`` recordings alone, where every cue starts at step 0; a reader reads a late task
  through its base task (:func:`memarena.reference.latents.covers`), and the plan says so. That is
  the same shift for every interface's reader: the stored comparison under
  ``results/comparison-late/`` measures what it costs each of them.
* In the privileged state the env reports ``state.cue_start_per_env`` (= L) and
  ``state.cue_steps_per_env`` as the step the cue *ends* (L + cue), so every consumer that reads the
  answer phase from ``cue_steps_per_env + empty_steps_per_env`` reads it right.
"""

from __future__ import annotations

import numpy as np

from memarena.cards.mikasa import _BY_ID, INSTALL_HINT, LONG_EPISODES, LONG_MEMORY, ORACLE, REQUIRES, RESIDENT_BYTES, SEED_BASE
from memarena.suites import ProtocolCard, ReportLayout, SuiteSpec, TaskSpec

PREFIX = "late/"
LEAD_STEPS = (50, 250)  # inclusive range of the lead, control steps
LEAD_SALT = 0x1A7E  # keeps the lead's generator apart from every generator MIKASA seeds from the same seed
BASES = (("RememberColor3-Long-VLA-v0", "RememberColor"), ("BunchOfColors3-Long-VLA-v0", "BunchOfColors"))


def lead_steps(seed: int) -> int:
    """The lead (control steps of empty table before the cue) of the episode with ``seed``."""
    lo, hi = LEAD_STEPS
    return int(np.random.default_rng([int(seed), LEAD_SALT]).integers(lo, hi + 1))


def base_task(task: str) -> str:
    """``late/RememberColor3-Long-VLA-v0`` -> ``RememberColor3-Long-VLA-v0``."""
    return task[len(PREFIX):] if task.startswith(PREFIX) else task


CARD = ProtocolCard(
    name="mikasa-late",
    title="MIKASA-Robo -Long colour tasks with a late cue (memarena's variant)",
    version="1",
    tasks=tuple(TaskSpec(PREFIX + base, family, _BY_ID[base][0] + LEAD_STEPS[1], LONG_EPISODES,
                         {"base_task": base, "lead_steps": list(LEAD_STEPS), "lead_salt": LEAD_SALT,
                          "memory_type": _BY_ID[base][1], "variant": "memarena"})
                for base, family in BASES),
    seed_base=SEED_BASE,
    success="once",
    metric="success_rate",
    aggregation="mean_over_tasks",
    control_hz=20.0,
    source="memarena adapters/mikasa_late.py (the lead) on mikasa_robo_suite/vla/memory_envs/"
           "{remember_color,bunch_of_colors}_vla.py (-Long ids: scene, cue and delay lengths, success)",
)

SUITE = SuiteSpec(card=CARD, memory=LONG_MEMORY, adapter="memarena.adapters.mikasa_late:MikasaLateAdapter",
                  requires=REQUIRES, install_hint=INSTALL_HINT, default_actor="reference", oracle=ORACLE,
                  checkpoints="mikasa-long", report=ReportLayout(label="MIKASA-Late", order=91),
                  resident_bytes=RESIDENT_BYTES)
