"""uavnav.eval"""
