//! EvoLogics S2C AT driver (in progress).
