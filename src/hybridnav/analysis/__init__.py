"""What the runs say beyond their metrics: what the switch picks by what is in view
(`in_view`), which inputs move it (`attribution`), what an agent does after a bump
(`collisions`), where its SPL goes (`efficiency`), and the episodes it fails, as a dataset to
train on (`curriculum`). Each reads committed evaluation runs (`hybridnav.eval`)."""
