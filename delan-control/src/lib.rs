//! PD + learned feed-forward control and online learning.
