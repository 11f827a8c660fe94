# Quicker, coarser processing for a first look between dives.
{}
