"""fmu_controller"""
