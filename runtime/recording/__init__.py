"""The Rerun recording every process of a run shares."""
