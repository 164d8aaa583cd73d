"""Pictures: per-step frames, episode GIFs, and the Fig. 4 / Fig. 7 plots."""
