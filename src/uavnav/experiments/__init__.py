"""uavnav.experiments"""
