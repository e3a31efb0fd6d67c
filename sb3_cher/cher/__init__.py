"""cher"""
