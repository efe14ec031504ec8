"""Named, seeded, statistical experiments reproducing the thesis's figures."""
