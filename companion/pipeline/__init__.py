"""What the live application and replay share: the companion config, the tracker built from
it, the frame loop, run scoring and run plots."""
