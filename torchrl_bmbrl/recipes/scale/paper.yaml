# scale=paper: the method recipes' own sizes (the paper's); nothing changes.
{}
