"""Analysis of recordings: replay figures (Table 4), comparisons (Table 3), and plots."""
