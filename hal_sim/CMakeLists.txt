# hal_sim/: the host simulation behind the HAL interfaces (laser head, pose
# feed, plate). Its sources arrive with the HAL; nothing is built here yet.
