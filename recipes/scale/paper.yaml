# @package _global_
# scale=paper: the method recipes' own sizes (the paper's); nothing changes.
scale: paper
