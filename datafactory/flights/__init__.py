"""Test flights (`datafactory fly`): the paper's exploration experiment.

Modules: ``config`` (the ``[flights]`` section; imports nothing from datafactory, so this
package file imports nothing either), ``voxels`` (the exposure map), ``motion`` (Goto /
Lookat pixels to a move, collisions), ``dynamics`` (how a move is flown: kinematic or a
pybullet drone), ``policies`` (the pilots and their registry),
``fly`` (one flight, and the driver), ``metrics`` (summaries beside the paper's figures),
``report`` (the QA page).
"""
