"""One module per ``optctl`` command; keep their top-level imports light."""
