"""The scenes shipped with emtaichi: one module per scene, ``emtaichi run NAME`` runs ``NAME.py`` here.

Adding a scene
--------------
1. Write ``emtaichi/scenes/NAME.py`` (NAME: letters, digits, underscores) defining a frozen parameter
   dataclass (``emtaichi.core.config.Config`` fields declared with ``param``, each with a unit and sane bounds
   on every size), a ``run(ctx)`` function and, at module level,
   ``scene = Scene("NAME", Params, run, quick={...}, doc="one line", needs=...)``; ``needs(params)``
   returns the memory and disk the run will take (``emtaichi.run.outputs.Needs``), checked before it starts.
   Import Taichi only inside ``run`` (after ``ctx.init_taichi``).
2. Add the thin wrapper ``scenes/NAME.py`` of the source tree, so ``python scenes/NAME.py`` works in a
   checkout (copy an existing one: it re-exports the module and calls ``scene.main()``).
3. Give it a test with ``--quick`` (``tests/``) and a line in the README's scene table.

During development a scene may also live only in ``./scenes/NAME.py`` (or a folder named in
``$EMTAICHI_SCENES``): ``emtaichi run`` and ``emtaichi list`` find it there too, but only the modules in
this package are installed with a wheel. Conventions: docs/model.md.

Layer rule (checked by tests/test_layers.py): it may import from emtaichi only: ``core``, ``excitation``, ``mechanics``, ``plane2d``, ``coupled``, ``analysis``, ``record``, ``run``, ``experiments``, ``accuracy``.
"""

MAY_IMPORT = ('core', 'excitation', 'mechanics', 'plane2d', 'coupled', 'analysis', 'record', 'run', 'experiments', 'accuracy')
