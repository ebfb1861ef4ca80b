"""Palletizing jobs: a job file, its check, the pick-place cycle, running and recording it.

Modules: ``spec`` (the job as data), ``load`` (the TOML file), ``footprint`` (2-D geometry),
``layout`` (targets, the stack, the check), ``cycle`` (each box's verified, timed motions),
``reuse`` (clearances kept across picks), ``world`` (the twin's PyBullet world with the stack
and the carried box), ``session`` (one driver session, the gripper), ``run`` (the job loop and
its report), ``recording`` (one MCAP per job), ``replay`` (the per-box table from a recording).
"""
