"""Pictures of the walk: the engine-free frame renderer and the side-by-side films.

:mod:`biped_bench.render.frame` draws one frame from a state; :mod:`biped_bench.render.film`
puts panels side by side, marks events and writes MP4 and GIF files.
"""
