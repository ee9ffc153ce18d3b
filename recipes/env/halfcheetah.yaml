# @package _global_
# MuJoCo HalfCheetah (gymnasium), the paper's locomotion benchmark: running and flipping are
# scored from the same exploration buffer. The schema's defaults are its settings.
env: HalfCheetah-v5
