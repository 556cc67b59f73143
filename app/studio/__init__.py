"""Toolaware Studio: the viser web app to configure a workcell, train for it and run it live.

Modules: :mod:`history` (undo/redo), :mod:`editor` (the one place that changes the workcell),
:mod:`scene` (draws a workcell), :mod:`configure_panel`, :mod:`live_panel` (its source: the
simulation, or :mod:`real_source`, a real arm), :mod:`train_panel`,
:mod:`client` (the web client served, with its render quality), :mod:`server` (puts it together).
"""
