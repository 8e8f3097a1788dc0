"""Virtual HIL: the string above the cut in software, the BHA on an emulated test stand."""
