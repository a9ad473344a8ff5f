"""The impression study: stimuli, rating sheets and their analysis (paper Sec. III)."""
