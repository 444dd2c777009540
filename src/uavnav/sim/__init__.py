"""uavnav.sim"""
