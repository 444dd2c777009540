"""uavnav.agents"""
