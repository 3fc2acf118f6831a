"""prt: all-frequency precomputed radiance transfer (Ng et al. 2003) with adaptive mesh subdivision
(Nishimoto, Iwasaki, Takagi, Yoshimoto). Pure numpy/scipy/embreex; never imports Mitsuba."""

__version__ = "0.1.0"
