"""The paper's experiments as tasks a run can drive.

A task is a dataclass whose fields are the recipe's ``[task]`` settings. It has ``genome``
("real" or "binary") and ``n_genes``, and:

- ``fitness(population) -> (P,)`` float64 fitness to maximize, for the whole population;
- ``solved(genome, best_fitness) -> bool``, the experiment's success test of the generation's
  fittest string and its fitness, where it has one (the
  cart-poles; tracking and identification have none and spend their whole budget);
- ``metrics(genome) -> dict`` of scalars logged each generation for the best string;
- ``figures(genome, history) -> {name: Figure}``, the paper's figures for the best string;
- ``summary(genome) -> dict``, the final figures of merit written to ``summary.json``;
- ``memory_estimate(batch, gradient) -> int``, the estimated peak bytes of a generation's
  evaluation of ``batch`` individuals (``gradient``: differentiated through, for
  backpropagation), which the run checks against the memory it may use before it allocates.

A task with a state of its own per run (`GymnasiumTask`: the run's seed and generation count,
observation statistics) also has ``start(seed, state)`` (called when the run is built, with
the checkpoint's state on resume), ``state_dict()`` (saved in the checkpoint), ``merit(stats)``
(the raw score of the generation's fittest, by which the run ranks its best when fitness is a
per-generation transform), ``policy_state()`` (saved with the best in ``best.pt``) and
``summary(genome, policy_state)``; a seed study runs such a task's seeds one after another.
"""
from neuroevo.tasks.arm import ArmTask
from neuroevo.tasks.cart_pole import CartPoleTask
from neuroevo.tasks.gymnasium import GymnasiumTask
from neuroevo.tasks.system_identification import SystemIdentificationTask

TASKS = {"cart_pole": CartPoleTask, "arm": ArmTask, "system_identification": SystemIdentificationTask,
         "gymnasium": GymnasiumTask}
