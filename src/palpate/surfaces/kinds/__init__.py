"""One module per surface kind; :mod:`palpate.surfaces.registry` lists them.

A kind module owns everything about its kind:

* ``CODE`` (its ``SurfaceParams.kind``, = its index in ``registry.KINDS``) and the layout of
  ``SurfaceParams.p``;
* its numba kernel ``eval_into(S, x, n, hess) -> phi`` (and ``grad_norm(S, x)`` when its
  raw function is not a distance);
* its shape class(es), subclasses of :class:`palpate.surfaces.base.Surface`, with
  ``describe``, ``spec`` and the MuJoCo geometry builder ``build_mujoco_geom``;
* its pydantic spec model(s), members of the scenario's discriminated union
  :data:`palpate.surfaces.registry.SurfaceSpec`;
* ``KIND``, the :class:`palpate.surfaces.base.SurfaceKind` record that ties them together.

See "Adding a surface kind" in ``docs/surfaces.md``.
"""
