# full TGM-VLA: optimized sampling + cleaning, colour inversion branch, intra- and cross-task mixup, coarse to fine.
# Everything is the default; the other variant files state only their difference from this one.
{}
