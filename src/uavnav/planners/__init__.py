"""uavnav.planners"""
