"""The time base, in one place: the simulation ticks at 20 Hz and frames are recorded at 5 Hz (the
paper's 5 fps). Both are defaults: a world may tick at its own rate (highway-env's) and a collection
may record at another; everything else reads the tick from `WorldView.dt` and the record rate from
the shard's `dataset` metadata.
"""

SIM_DT = 0.05  # seconds per simulation tick (20 Hz)
RECORD_HZ = 5.0  # recorded frames per second
