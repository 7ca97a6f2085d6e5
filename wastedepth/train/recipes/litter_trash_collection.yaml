# The real litter photos of ../shared/data/litter_trash_collection (CC BY 4.0, Roboflow
# "trash_collection_self"; read its SOURCE.md) in the Ultralytics layout, as the bundled detector
# was trained and chosen on: train = the 435-image train subset, val = the upstream valid split
# (checkpoints and thresholds are chosen on it), test = the upstream test split (measured once,
# never chosen on). Its upstream data.yaml names paths of the original repository and misses
# class 6, which appears once in train.
path: ../../../../shared/data/litter_trash_collection
train: train_subset/images
val: valid/images
test: test/images
names: [bottle, cups, drink-cans, drink-packets, styrofoam, wrappers, plastic-trash]
# The set's classes in the paper's four (a wastedepth key, the default of `wastedepth train` and
# `wastedepth eval --part detector`): drink bottles are PET, the cups paper (as looked at in
# crops of the valid split), styrofoam, wrappers and plastic-trash plastic, drink packets Tetra
# Pak cartons, drink cans metal. The set has no glass: that class comes from the simulator only.
class_map: bottle=plastic,cups=carton,drink-cans=metal,drink-packets=carton,styrofoam=plastic,wrappers=plastic,plastic-trash=plastic
