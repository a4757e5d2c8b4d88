"""Speed benchmarks (``make bench``); each module writes its report under reports/bench/."""
