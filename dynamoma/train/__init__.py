"""Everything that needs the simulator to learn: the vectorised training environment
(:mod:`~dynamoma.train.vec_env`), the teacher's privileged observation
(:mod:`~dynamoma.train.privileged`), the reward (:mod:`~dynamoma.train.rewards`) and the
policy's three training stages with rsl-rl (:mod:`~dynamoma.train.stages`)."""
