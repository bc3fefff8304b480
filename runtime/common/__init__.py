"""Process plumbing shared by every tier: errors, typed config I/O, stage timings, the allocator, ragged helpers."""
