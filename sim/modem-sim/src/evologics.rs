//! A simulated EvoLogics S2C modem (in progress).
