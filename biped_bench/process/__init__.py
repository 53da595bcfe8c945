"""The process layer: stop signals (:mod:`.interrupt`), CPU placement of workers
(:mod:`.placement`), pools of worker processes (:mod:`.pool`) and consoles (:mod:`.console`)."""
