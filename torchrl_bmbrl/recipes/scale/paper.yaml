# scale=paper: the method recipes' own sizes (the paper's, reference.md §3); nothing changes.
{}
