"""The learned world transition model and what makes it: :mod:`models.world.world_model` (the
network, its checkpoints and :class:`~models.world.world_model.DeepWorldModel`, a
:class:`cbfqp.world_model.WorldModel`), :mod:`models.world.data` (shards of simulator
rollouts), :mod:`models.world.train_world_model`, :mod:`models.world.validate` and
:mod:`models.world.geometry` (the torch twins of the filter's geometry)."""
