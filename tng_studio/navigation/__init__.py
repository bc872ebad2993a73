"""Goal-directed TNG navigation: the models a navigator needs (:mod:`.bundle`), planning on the
graph (:mod:`.planner`), the navigator state machine (:mod:`.navigator`), and — simulator only —
the safety driver that measures percentage autonomy (:mod:`.safety`), episodes (:mod:`.episode`)
and the paper's experiments (:mod:`.experiments`).

The navigator sees only what a robot has: camera images and wheel odometry. Ground truth is
confined to :mod:`.safety` and the scoring in :mod:`.episode`.
"""
