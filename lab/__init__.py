"""Tools that drive the roles from above: benchmarks, evaluations, soak, show, report,
the segmentation experiment and test-case generation. May import anything; nothing imports it."""
