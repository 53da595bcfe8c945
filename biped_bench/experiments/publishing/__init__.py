"""What leaves the machine: the report, light packs of results, videos."""
