"""Experiments as recipes: a checked-in ``recipes/NAME/recipe.toml`` says which datafactory
commands make a headline result and which figures to read from what they write;
``datafactory experiment NAME`` runs it and writes ``recipes/NAME/results.json`` (the
figures, the machine, the code version, the date and the manifests' hashes), and
BENCHMARKS.md is rendered from those files.

- :mod:`~datafactory.experiments.recipe`: the recipe file's model, read and checked in one
  place (a bad recipe is one line naming the file and the key);
- :mod:`~datafactory.experiments.plan`: the commands a recipe runs, with a flights recipe's
  seeds and dynamics expanded into derived manifests;
- :mod:`~datafactory.experiments.figures`: the figures read back from the outputs (pure:
  dicts and text in, figures out);
- :mod:`~datafactory.experiments.runner`: runs the commands, records the machine and writes
  ``results.json`` atomically;
- :mod:`~datafactory.experiments.render`: results files to the Markdown page.
"""
