"""Quality assurance: the accuracy benchmark against the statistical bound, and result comparison for CI."""
