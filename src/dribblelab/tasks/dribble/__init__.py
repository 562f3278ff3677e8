"""The dribbling task: registered ids for the stages, the depth task and the
evaluation conditions (see :mod:`dribblelab.tasks.dribble.stages`)."""

from mjlab.tasks.registry import register_mjlab_task

from dribblelab.tasks.dribble import stages
from dribblelab.tasks.dribble.env_cfg import (
  make_dribble_env_cfg,
  make_walk_env_cfg,
  module_in_loop,
)
from dribblelab.tasks.dribble.mdp.privileged_errors import PrivilegedErrors
from dribblelab.tasks.dribble.rl_cfg import TeacherRequiredRunner, dribble_runner_cfg


def _frozen_encoder_rl_cfg():
  """The runner config of the robust fine-tunes: the privileged encoder frozen."""
  rl_cfg = dribble_runner_cfg()
  rl_cfg.algorithm.freeze_encoder = True  # type: ignore[attr-defined]
  return rl_cfg


def _register(
  task_id: str,
  scene: stages.SceneParams,
  vision: bool = False,
  runner_cls: type | None = None,
  privileged_errors: PrivilegedErrors | None = None,
  freeze_encoder: bool = False,
) -> None:
  rl_cfg = _frozen_encoder_rl_cfg() if freeze_encoder else dribble_runner_cfg()
  register_mjlab_task(
    task_id=task_id,
    env_cfg=make_dribble_env_cfg(
      scene, vision=vision, privileged_errors=privileged_errors
    ),
    play_env_cfg=make_dribble_env_cfg(scene, vision=vision, play=True),
    rl_cfg=rl_cfg,
    runner_cls=runner_cls,
  )


for _stage, _scene in stages.STAGES.items():
  # Stages 1-3 need the stage-0 teacher: mjlab's `train` is refused on them.
  _register(
    stages.stage_task_id(_stage),
    _scene,
    runner_cls=TeacherRequiredRunner if _stage > 0 else None,
  )
_register(stages.DEPTH_TASK_ID, stages.DEPTH_SCENE, vision=True)
_register(
  stages.ROBUST_TASK_ID,
  stages.ROBUST_SCENE,
  runner_cls=TeacherRequiredRunner,
  privileged_errors=PrivilegedErrors(),
  freeze_encoder=True,
)
register_mjlab_task(
  task_id=stages.ROBUST_MODULE_TASK_ID,
  env_cfg=module_in_loop(make_dribble_env_cfg(stages.ROBUST_SCENE, vision=True)),
  play_env_cfg=make_dribble_env_cfg(stages.ROBUST_SCENE, vision=True, play=True),
  rl_cfg=_frozen_encoder_rl_cfg(),
  runner_cls=TeacherRequiredRunner,
)
for _condition, _scene in stages.CONDITIONS.items():
  _register(stages.CONDITION_TASK_IDS[_condition], _scene)
register_mjlab_task(
  task_id=stages.WALK_TASK_ID,
  env_cfg=make_walk_env_cfg(),
  play_env_cfg=make_walk_env_cfg(play=True),
  rl_cfg=dribble_runner_cfg(),
)
